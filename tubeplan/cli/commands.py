"""The command line: a thin click layer over the library (README.md).

Each command parses its options, calls one library function and maps :class:`TubeplanError`
to one message on stderr and the exit status listed in README.md. ``--debug`` shows tracebacks.
Commands import their library modules lazily so that ``tubeplan --help`` stays fast.
"""
from __future__ import annotations

import contextlib
import functools
import logging
import os
import re
import signal
import sys
import threading
import traceback
from fractions import Fraction

import click

from tubeplan import __version__
from tubeplan.core import limits
from tubeplan.core.errors import OutputError, TubeplanError, printable
from tubeplan.core.streams import STDERR, STDOUT, stream_error, write_stdout, write_stream

__all__ = ["main", "cli", "Settings"]


class Settings:
    """Options common to every command: verbosity and debugging."""

    def __init__(self):
        self.quiet = False
        self.verbose = 0
        self.debug = False

    @property
    def show_progress(self) -> bool:
        """Progress bars only when not quiet and stderr is a terminal."""
        return not self.quiet and sys.stderr is not None and sys.stderr.isatty()

    def info(self, message: str) -> None:
        """A human message on stderr (suppressed by ``-q``); its lines are the library's, escaped there."""
        if not self.quiet:
            _stderr(_in_command(message))

    def warn(self, message: str) -> None:
        """``warning: MESSAGE`` on stderr, one line (suppressed by ``-q``, like the log's warnings)."""
        if not self.quiet:
            _stderr(f"warning: {_in_command(printable(message))}")


def _in_command(message: str) -> str:
    """``message`` with parameter names written as the running command's flags (see :func:`_as_flags`)."""
    ctx = click.get_current_context(silent=True)
    return _as_flags(message, ctx.command) if ctx is not None else message


def _stderr(line: str) -> None:
    """One line on stderr; a stderr that cannot take it is an :class:`OutputError` (exit status 2)."""
    write_stream(sys.stderr, line + "\n", STDERR)


_RESEND_DELAY = 0.05  # s


def _is_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` is a Ctrl-C: a ``KeyboardInterrupt``, or an error raised because of one, as
    CPython does when it lands inside a compiled call (``SystemError``: a solver library's call),
    inside the initialisation of a compiled module (``ImportError``) or of a class
    (``RuntimeError`` from ``__set_name__``)."""
    return isinstance(exc, KeyboardInterrupt) or isinstance(exc.__cause__ or exc.__context__, KeyboardInterrupt)


def _interrupt_again(unraisable) -> None:
    """``sys.unraisablehook``: a Ctrl-C that Python could not raise, because it landed in a callback
    whose exceptions are ignored (the import system's lock clean-up, a finaliser), is sent again a
    moment later, when the code that was interrupted runs again; anything else is reported as Python
    does. (Sent at once, it would land in this hook, whose exceptions are ignored too.)"""
    if unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt):
        again = threading.Timer(_RESEND_DELAY, os.kill, (os.getpid(), signal.SIGINT))
        again.daemon = True
        again.start()
    else:
        sys.__unraisablehook__(unraisable)


def _exit_interrupted():
    """Ctrl-C: say so (if stderr takes it) and exit 130, as shells report a SIGINT."""
    try:
        _stderr("interrupted")
    except OutputError:
        pass
    sys.exit(130)


@contextlib.contextmanager
def _interrupt_exits(debug: bool = False):
    """A Ctrl-C inside the block (see :func:`_is_interrupt`) exits 130 (:func:`_exit_interrupted`);
    with ``debug`` it propagates, and so does any other exception."""
    try:
        yield
    except (KeyboardInterrupt, Exception) as exc:  # not SystemExit
        if debug or not _is_interrupt(exc):
            raise
        _exit_interrupted()


_PARAMETER = re.compile(r"`([a-z][a-z0-9_]*)`")


def _as_flags(message: str, command: click.Command) -> str:
    """``message`` with the library's parameter names (```max_pairs```) written as this command's flags.

    The library names a parameter of its functions in backquotes; when the command has an option
    for it (click names an option's parameter after its flag, ``--max-pairs`` -> ``max_pairs``),
    the user reads the flag they can type. Other backquoted words stay as they are.
    """
    flags = {p.name: max(p.opts, key=len) for p in command.params if isinstance(p, click.Option) and p.name}

    def flag(match: re.Match) -> str:
        return flags.get(match.group(1), match.group(0))

    return _PARAMETER.sub(flag, message)


def _exit_with_error(message: str, status: int):
    """Print ``error: MESSAGE`` and exit with ``status``, or with 2 when even that cannot be written."""
    try:
        _stderr(f"error: {message}")
    except OutputError:
        status = 2
    sys.exit(status)


class _CheckedStream:
    """A standard stream whose failed writes raise :class:`OutputError` naming it.

    Installed by :func:`main` for the text click writes itself (``--help``, ``--version``, a usage
    message), which would otherwise end in a traceback, or, for a broken pipe, in a silent exit 1.
    """

    def __init__(self, stream, name: str):
        self._stream, self._name = stream, name

    def write(self, text):
        if isinstance(text, str) and not text:  # click probes streams with empty writes: nothing to write
            return 0
        try:
            return self._stream.write(text)
        except (OSError, ValueError) as exc:
            raise stream_error(self._stream, self._name, exc) from None

    def flush(self):
        try:
            self._stream.flush()
        except (OSError, ValueError) as exc:
            raise stream_error(self._stream, self._name, exc) from None

    def __getattr__(self, name):
        return getattr(self._stream, name)


def _set_quiet(ctx, _param, value):
    if value:
        ctx.ensure_object(Settings).quiet = True


def _set_verbose(ctx, _param, value):
    if value:
        ctx.ensure_object(Settings).verbose += value


def _set_debug(ctx, _param, value):
    if value:
        ctx.ensure_object(Settings).debug = True


class _PrintableFormatter(logging.Formatter):
    """Log messages with their control characters escaped: they carry region ids and file names."""

    def formatMessage(self, record):
        return printable(super().formatMessage(record))


def _configure_logging(settings: Settings) -> None:
    level = logging.DEBUG if settings.verbose > 1 else logging.INFO if settings.verbose else logging.WARNING
    if settings.quiet:
        level = logging.ERROR
    logging.basicConfig(level=level, format="%(message)s", stream=sys.stderr, force=True)
    for handler in logging.getLogger().handlers:
        handler.setFormatter(_PrintableFormatter("%(message)s"))


def common_options(fn):
    """``-q/--quiet``, ``-v/--verbose``, ``--debug``, accepted after the command name too."""
    fn = click.option("-q", "--quiet", is_flag=True, expose_value=False, callback=_set_quiet, is_eager=True,
                      help="No progress bars or human messages.")(fn)
    fn = click.option("-v", "--verbose", count=True, expose_value=False, callback=_set_verbose, is_eager=True,
                      help="More detail on stderr (repeat for more).")(fn)
    fn = click.option("--debug", is_flag=True, expose_value=False, callback=_set_debug, is_eager=True,
                      help="Show Python tracebacks of errors.")(fn)
    return fn


def command(group, name=None, **kwargs):
    """Register a command on ``group`` with the common options and error handling."""

    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kw):
            settings = click.get_current_context().ensure_object(Settings)
            _configure_logging(settings)
            try:
                with _interrupt_exits(settings.debug):
                    return fn(settings, *args, **kw)
            except TubeplanError as exc:
                if settings.debug:  # the traceback as well, and the same exit status
                    traceback.print_exc(file=sys.stderr)
                _exit_with_error(_in_command(str(exc)), exc.exit_status)

        return group.command(name, **kwargs)(common_options(wrapper))

    return decorate


class _Commands(click.Group):
    """The group of commands: a Ctrl-C while click reads the command line, or on the way into or out
    of a command, ends as one inside a command does (click alone would print "Aborted!" and exit 1)."""

    def make_context(self, *args, **kwargs):
        with _interrupt_exits():
            return super().make_context(*args, **kwargs)

    def invoke(self, ctx):
        with _interrupt_exits():
            return super().invoke(ctx)


@click.group(cls=_Commands, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="tubeplan")
@common_options
@click.pass_context
def cli(ctx):
    """Plan robot missions with timed tasks (MITL) that provably meet their deadlines.

    \b
    mission.yaml --check--> diagnostics
    mission.yaml --abstract--> wts.json --synth--> run.json --execute--> report.json + plots
    """
    ctx.ensure_object(Settings)


def _hold_closed_descriptors() -> None:
    """Open the null device on standard descriptors closed at start (``>&-``).

    Python already reports such a stream as ``None`` (and a write to it fails as closed); without
    this, the next file opened (a lock, an output) would get descriptor 1 or 2, and whatever a
    solver library prints would land in it.
    """
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            os.open(os.devnull, os.O_RDWR)  # the lowest free descriptor: fd, the lower ones being open


def main():
    _hold_closed_descriptors()
    if sys.stdout is not None:
        sys.stdout = _CheckedStream(sys.stdout, STDOUT)
    if sys.stderr is not None:
        sys.stderr = _CheckedStream(sys.stderr, STDERR)
    sys.unraisablehook = _interrupt_again
    try:
        with _interrupt_exits():  # a Ctrl-C between a command's own handler and the exit
            cli(prog_name="tubeplan")
    except OutputError as exc:  # click's own text (help, version, usage) could not be written
        _exit_with_error(str(exc), 2)
    finally:
        # the command is over: a late Ctrl-C ends the process by the signal (status 130 in a
        # shell), not by a KeyboardInterrupt in the interpreter's shutdown
        signal.signal(signal.SIGINT, signal.SIG_DFL)


# The defaults are the library's (tubeplan.stages.abstract and tubeplan.stages.simulate), repeated so that
# --help stays fast.
_MAX_PAIRS, _CONNECT_TIMEOUT, _STALL_TIMEOUT = 10_000, 30.0, 600.0


def cluster_options(fn):
    """``--max-pairs``, ``--connect-timeout`` and ``--stall-timeout`` of ``abstract`` and ``run``."""
    fn = click.option("--stall-timeout", type=click.FloatRange(min=0, min_open=True), default=_STALL_TIMEOUT,
                      show_default=True, metavar="SECONDS",
                      help="With --scheduler: give up (exit 2) when no pair finishes for this long; "
                           "finished pairs stay in the cache.")(fn)
    fn = click.option("--connect-timeout", type=click.FloatRange(min=0, min_open=True), default=_CONNECT_TIMEOUT,
                      show_default=True, metavar="SECONDS",
                      help="With --scheduler: give up (exit 2) when the scheduler does not answer within this.")(fn)
    fn = click.option("--max-pairs", type=click.IntRange(min=1), default=_MAX_PAIRS, show_default=True,
                      help="Refuse (exit 2) to simulate more pairs than this (cached pairs do not count).")(fn)
    return fn



# ---------------------------------------------------------------------------------------------
# Commands, one per pipeline stage (README.md). Each body calls one library function.


@command(cli, "check")
@click.argument("mission", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON instead of text.")
@click.option("--plot", "plot", type=click.Path(), default=None, metavar="FILE",
              help="Also draw a preview of the mission (.png, .svg or .pdf): regions grown by the tube, the "
                   "tightened workspace, where the robot can be held at rest, and what fails.")
@click.option("--allow-unused-propositions", is_flag=True,
              help="Go on when the formula names a proposition that no region carries (it is false everywhere); "
                   "without it that is refused, as by run.")
def check_command(settings, mission, as_json, plot, allow_unused_propositions):
    """Validate MISSION and report whether the tube-NMPC method can work on it.

    The report goes to stdout (text, or JSON with --json). Exit status 0: no errors (warnings
    allowed); 1: errors that make the mission infeasible; 2: malformed mission file. A preview
    that cannot be written is a warning on stderr; the exit status stays the check's.
    """
    from tubeplan.model.formats import dumps
    from tubeplan.stages.checkreport import CheckReport
    from tubeplan.stages.checkteam import check_any_file

    if plot is not None:
        from tubeplan.core.outputs import ensure_writable
        from tubeplan.report.preview import check_preview_path

        check_preview_path(plot)
        try:
            ensure_writable(plot)
        except OutputError as exc:  # a preview is a by-product: the check goes on (README.md)
            settings.warn(f"preview not written: {exc}")
            plot = None
    report = check_any_file(mission, allow_unused_propositions=allow_unused_propositions)
    write_stdout(dumps(report.to_dict()) if as_json else report.render())
    if plot is not None:
        from tubeplan.report.preview import write_preview

        try:
            if not isinstance(report, CheckReport):
                raise OutputError("a preview draws one robot, and this is a team mission")
            write_preview(report, plot)
            settings.info(printable(f"preview written to {plot}"))
        except OutputError as exc:
            settings.warn(f"preview not written: {exc}")
    sys.exit(report.exit_status)


@command(cli, "synth")
@click.argument("wts", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("--formula", default=None, help="MITL formula; overrides the WTS's mission.specification.")
@click.option("-o", "--output", default="-", show_default=True, help="Run file to write (- = stdout).")
@click.option("--export-tba", type=click.Path(dir_okay=False), default=None,
              help="Also write the timed Büchi automaton, restricted to the runs of WTS (.tck for TChecker, .dot, "
                   ".json).")
@click.option("--export-product", type=click.Path(dir_okay=False), default=None,
              help="Also write the automaton and a timed automaton of WTS as one network (.tck for tck-liveness; "
                   ".xml for UPPAAL, with its query in a .q file of the same name).")
@click.option("--max-formula-size", type=click.IntRange(min=1), default=limits.MAX_FORMULA_SIZE, show_default=True,
              help="Most operators and propositions of the formula.")
@click.option("--max-product-nodes", type=click.IntRange(min=1), default=limits.MAX_PRODUCT_NODES,
              show_default=True, help="Most nodes of the product of the WTS and the automaton (about 1.5 kB each).")
@click.option("--max-clock-ticks", type=click.IntRange(min=1), default=limits.MAX_CLOCK_TICKS, show_default=True,
              help="Largest time bound of the formula, in ticks of the time unit (the GCD of durations and bounds).")
@click.option("--max-export-edges", type=click.IntRange(min=1), default=limits.MAX_EXPORT_EDGES, show_default=True,
              help="Most edges of the exported automaton (--export-tba, --export-product).")
@click.option("--max-lasso-search", type=click.IntRange(min=0), default=limits.MAX_LASSO_SEARCH, show_default=True,
              help="Most paths and candidates examined in the search for a WTS lasso shorter than the product's; "
                   "past it the product's least lasso is kept and the run file says so under 'least'.")
@click.option("--time-margin", type=click.FloatRange(min=0), default=None, metavar="SECONDS",
              help="Delay the plan must tolerate: the least plan whose arrivals may all be this much later in "
                   "total, leg by leg, with the formula still met (default: the mission's planning.time_margin, "
                   "or 0).")
def synth_command(settings, wts, formula, output, export_tba, export_product, max_formula_size, max_product_nodes,
                  max_clock_ticks, max_export_edges, max_lasso_search, time_margin):
    """Find a run of WTS of least duration that satisfies the MITL formula.

    Exit status 0: run found; 1: no accepting run (the run file says why); 2: malformed input.
    """
    from tubeplan.stages.synth import synth_file

    update, close = _progress_bar(settings, "export") if export_tba or export_product else (None, lambda: None)
    try:
        run = synth_file(wts, formula, output, export_tba, export_product=export_product,
                         max_formula_size=max_formula_size, max_product_nodes=max_product_nodes,
                         max_clock_ticks=max_clock_ticks, max_export_edges=max_export_edges,
                         max_lasso_search=max_lasso_search, progress=update,
                         time_margin=None if time_margin is None else Fraction(repr(time_margin)))
    finally:
        close()
    if not run.satisfiable:
        settings.info(printable(f"no accepting run: {run.reason}"))
        sys.exit(1)
    prefix = run.cycle[0].time
    settings.info(f"run found: prefix {float(prefix):g} s + period {float(run.period):g} s = "
                  f"{run.extra['duration']} s (product: {run.extra['product']['nodes']} nodes built)")
    margin = run.extra.get("time_margin")
    if margin:
        kept = margin["per_leg_right"]
        kept = "any delay" if kept == "inf" else "n/a" if kept is None else f"{kept} s"
        settings.info(f"time margin: asked {margin['required']} s, the plan keeps {kept} (per-leg delays)")


@command(cli, "abstract")
@click.argument("mission", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("-o", "--output", default="-", show_default=True, help="WTS file to write (- = stdout).")
@click.option("--workers", type=int, default=None, help="Local worker processes (default: number of CPUs).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the pairs on an existing Dask distributed cluster (tcp://HOST:PORT).")
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of per-pair results; unchanged pairs are not simulated again.")
@click.option("--pairs", default=None, metavar="A:B,...", help="Only these ordered pairs.")
@click.option("--trajectories", is_flag=True,
              help="Keep every transition's nominal trajectory and tube radius in the WTS (docs/formats.md).")
@cluster_options
def abstract_command(settings, mission, output, workers, scheduler, cache_dir, pairs, trajectories, max_pairs,
                     connect_timeout, stall_timeout):
    """Simulate the tube-NMPC closed loop for every ordered pair of regions; write the WTS.

    Exit status 0: WTS written; 1: mission infeasible (errors of `tubeplan check`); 2: malformed input,
    or a cluster that does not answer or makes no progress.
    """
    from tubeplan.stages.abstract import abstract_file

    wts = abstract_file(mission, output, workers=workers, scheduler=scheduler, cache_dir=cache_dir,
                        pairs=pairs, progress=settings.show_progress, max_pairs=max_pairs,
                        connect_timeout=connect_timeout, stall_timeout=stall_timeout, say=settings.info,
                        trajectories=trajectories)
    st = wts.stats or {}
    settings.info(f"{len(wts.transitions)} transitions, {len(wts.rejected)} rejected "
                  f"({st['simulated']} simulated, {st['cached']} cached) in {st['wall_s']:.1f} s")


def _progress_bar(settings: Settings, desc: str):
    """``(update, close)``: a tqdm callback ``(done, total)`` on stderr and its closer (None and a no-op when off)."""
    if not settings.show_progress:
        return None, lambda: None
    from tqdm import tqdm

    bar = tqdm(desc=desc, unit="step", file=sys.stderr, leave=False)

    def update(done, total):
        bar.total = total
        bar.n = done
        bar.refresh()

    return update, bar.close


@command(cli, "execute")
@click.argument("mission", type=click.Path(dir_okay=False, allow_dash=True))
@click.argument("run", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("-o", "--output", default="-", show_default=True, help="Report file to write (- = stdout).")
@click.option("--plots", type=click.Path(file_okay=False), default=None, help="Folder for the figures.")
@click.option("--plot-format", default="png", show_default=True, help="png, svg or pdf.")
@click.option("--cycles", type=int, default=None,
              help="Repetitions of the cycle to replay (default: until every finite bound has passed, plus one).")
@click.option("--trials", type=int, default=0, show_default=True,
              help="Trials under admissible disturbances that try to break the plan: worst-direction, "
                   "optimised, bang-bang and random, in turn.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the Monte Carlo disturbances.")
@click.option("--formula", default=None, help="MITL formula; overrides the run's own.")
@click.option("--allow-mismatch", is_flag=True,
              help="Execute a run planned on another mission (or before an edit); the report says so.")
@click.option("--html", "html", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="Also write the report as one self-contained HTML page, every figure embedded.")
@click.option("--wts", "wts", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="With --html: the WTS the run was planned on; its transitions and rejected pairs go in the page.")
@click.option("--max-replay-steps", type=click.IntRange(min=1), default=limits.MAX_REPLAY_STEPS, show_default=True,
              help="Sampling steps execute replays in all, the trials' included (about 4 ms each).")
def execute_command(settings, mission, run, output, plots, plot_format, cycles, trials, seed, formula,
                    allow_mismatch, html, wts, max_replay_steps):
    """Replay RUN through the controller on the uncertain system of MISSION and check the formula.

    Exit status 0: satisfied (on the realised timed run and on the sampled trajectory); 1: violated;
    2: malformed input. A short summary goes to stderr, the report (JSON) to stdout or -o.
    """
    from tubeplan.cli.pipeline import execute_file

    update, close = _progress_bar(settings, "execute")
    try:
        ex = execute_file(mission, run, output, plots=plots, plot_format=plot_format, cycles=cycles,
                          trials=trials, seed=seed, formula=formula, progress=update,
                          allow_mismatch=allow_mismatch, warn=settings.warn, html=html, wts=wts,
                          max_replay_steps=max_replay_steps)
    finally:
        close()
    settings.info(ex.summary())
    sys.exit(0 if ex.satisfied else 1)


@command(cli, "run")
@click.argument("mission", type=click.Path(dir_okay=False))
@click.option("--out", "out", type=click.Path(), required=True,
              help="Folder for wts.json, run.json, report.json, report.html, plots/ and the pair cache.")
@click.option("--workers", type=int, default=None, help="Local worker processes for abstract.")
@click.option("--scheduler", default=None, metavar="ADDRESS", help="Dask scheduler for abstract.")
@click.option("--plot-format", default="png", show_default=True, help="png, svg or pdf.")
@click.option("--trials", type=int, default=0, show_default=True,
              help="Trials under adversarial and random disturbances in execute.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the Monte Carlo disturbances.")
@click.option("--allow-unused-propositions", is_flag=True,
              help="Go on when the formula names a proposition that no region carries (it is false everywhere).")
@cluster_options
def run_command(settings, mission, out, workers, scheduler, plot_format, trials, seed, allow_unused_propositions,
                max_pairs, connect_timeout,
                stall_timeout):
    """Check, abstract, synth and execute MISSION in one go, writing everything under --out.

    Exit status: that of the first failing stage, else 0.
    """
    from tubeplan.cli.pipeline import run_mission

    result = run_mission(mission, out, workers=workers, scheduler=scheduler, plot_format=plot_format,
                         trials=trials, seed=seed, progress=settings.show_progress, say=settings.info,
                         warn=settings.warn, max_pairs=max_pairs, connect_timeout=connect_timeout,
                         stall_timeout=stall_timeout, allow_unused_propositions=allow_unused_propositions)
    if result.status:
        _stderr(_in_command(result.message))
    else:
        settings.info(result.message)
    times = ", ".join(f"{k} {v:.1f} s" for k, v in result.seconds.items())
    settings.info(f"stages: {times}")
    sys.exit(result.status)


@command(cli, "evaluate")
@click.argument("run", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("--formula", default=None, metavar="TEXT", help="Formula to check (default: the run's own).")
@click.option("--max-formula-size", type=click.IntRange(min=1), default=limits.MAX_FORMULA_SIZE, show_default=True,
              help="Most operators and propositions of the formula.")
@click.option("--robustness", is_flag=True,
              help="Also print the time robustness: how far the arrivals may move before the verdict changes.")
def evaluate_command(settings, run, formula, max_formula_size, robustness):
    """Check the timed run in RUN (- for stdin) against a formula with the reference evaluator.

    Prints "satisfied" or "violated: CONJUNCT: why" on stdout, with --robustness a second line
    "time robustness: ...". Exit status 0: satisfied; 1: violated; 2: malformed input (including
    a run file that holds no run).
    """
    from tubeplan.logic.evaluator import evaluate_run
    from tubeplan.model.formats import load_run

    if robustness:
        from tubeplan.logic.timing import evaluate_robustness

        verdict, line = evaluate_robustness(load_run(run), formula, max_formula_size=max_formula_size)
        write_stdout(printable(verdict) + "\n" + printable(line) + "\n")
    else:
        verdict = evaluate_run(load_run(run), formula, max_formula_size=max_formula_size)
        write_stdout(printable(verdict) + "\n")
    sys.exit(0 if verdict.satisfied else 1)


# ---------------------------------------------------------------------------------------------
# Helpers for writing mission files: the schemas and new missions.


@command(cli, "schema")
@click.argument("name", metavar="NAME")
def schema_command(settings, name):
    """Print the JSON Schema (draft 2020-12) of NAME: mission, wts, run or report.

    The mission schema lets editors check a mission file that names it on its first line,
    "# yaml-language-server: $schema=mission.schema.json". Exit status 0: printed; 2: unknown NAME.
    """
    from tubeplan.model.schema import schema_text

    write_stdout(schema_text(name))


def _team_tag(text: str) -> str:
    """``[team of N robots] `` before the description of an example that is a team mission, else nothing."""
    import yaml

    robots = yaml.safe_load(text).get("robots")
    return f"[team of {len(robots)} robots] " if isinstance(robots, list) else ""


@command(cli, "init")
@click.argument("file", required=False, default="-", type=click.Path(allow_dash=True))
@click.option("--example", "example", default=None, metavar="NAME",
              help="Copy the example mission NAME instead of the template (see --list).")
@click.option("--list", "list_examples", is_flag=True, help="List the example missions and exit.")
@click.option("--force", is_flag=True, help="Overwrite FILE if it exists.")
def init_command(settings, file, example, list_examples, force):
    """Write a commented mission template, or an example mission, to FILE (default: - = stdout).

    Exit status 0: written; 2: FILE exists (without --force), cannot be written, or the example is unknown.
    """
    from tubeplan.cli.init import TEMPLATE, example_description, example_names, example_text, write_mission

    if list_examples:
        names = example_names()
        width = max(len(n) for n in names)
        texts = {n: example_text(n) for n in names}
        write_stdout("".join(f"{n:<{width}}  {_team_tag(text)}{printable(example_description(text))}\n"
                             for n, text in texts.items()))
        return
    write_mission(file, TEMPLATE if example is None else example_text(example), force=force)
