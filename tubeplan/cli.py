"""The command line: a thin click layer over the library (SPEC section 2).

Each command parses its options, calls one library function and maps :class:`TubeplanError`
to one message on stderr and the exit status of SPEC section 2. ``--debug`` shows tracebacks.
Commands import their library modules lazily so that ``tubeplan --help`` stays fast.
"""
from __future__ import annotations

import functools
import logging
import sys

import click

from tubeplan import __version__
from tubeplan.errors import TubeplanError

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
        return not self.quiet and sys.stderr.isatty()

    def info(self, message: str) -> None:
        """A human message on stderr (suppressed by ``-q``)."""
        if not self.quiet:
            click.echo(message, err=True)


def _set_quiet(ctx, _param, value):
    if value:
        ctx.ensure_object(Settings).quiet = True


def _set_verbose(ctx, _param, value):
    if value:
        ctx.ensure_object(Settings).verbose += value


def _set_debug(ctx, _param, value):
    if value:
        ctx.ensure_object(Settings).debug = True


def _configure_logging(settings: Settings) -> None:
    level = logging.DEBUG if settings.verbose > 1 else logging.INFO if settings.verbose else logging.WARNING
    if settings.quiet:
        level = logging.ERROR
    logging.basicConfig(level=level, format="%(message)s", stream=sys.stderr, force=True)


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
                return fn(settings, *args, **kw)
            except TubeplanError as exc:
                if settings.debug:
                    raise
                click.echo(f"error: {exc}", err=True)
                sys.exit(exc.exit_status)
            except KeyboardInterrupt:
                if settings.debug:
                    raise
                click.echo("interrupted", err=True)
                sys.exit(130)

        return group.command(name, **kwargs)(common_options(wrapper))

    return decorate


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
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


def main():
    cli(prog_name="tubeplan")



# ---------------------------------------------------------------------------------------------
# Commands, one per pipeline stage (SPEC section 2). Each body calls one library function.


@command(cli, "check")
@click.argument("mission", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON instead of text.")
def check_command(settings, mission, as_json):
    """Validate MISSION and report whether the tube-NMPC method can work on it.

    The report goes to stdout (text, or JSON with --json). Exit status 0: no errors (warnings
    allowed); 1: errors that make the mission infeasible; 2: malformed mission file.
    """
    from tubeplan.check import check_file
    from tubeplan.formats import dumps

    report = check_file(mission)
    click.echo(dumps(report.to_dict()) if as_json else report.render(), nl=False)
    sys.exit(report.exit_status)


@command(cli, "synth")
@click.argument("wts", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("--formula", default=None, help="MITL formula; overrides the WTS's mission.specification.")
@click.option("-o", "--output", default="-", show_default=True, help="Run file to write (- = stdout).")
@click.option("--export-tba", type=click.Path(dir_okay=False), default=None,
              help="Also write the timed Büchi automaton (.tck for TChecker, .dot, .json).")
def synth_command(settings, wts, formula, output, export_tba):
    """Find a run of WTS of least duration that satisfies the MITL formula.

    Exit status 0: run found; 1: no accepting run (the run file says why); 2: malformed input.
    """
    from tubeplan.synth import synth_file

    run = synth_file(wts, formula, output, export_tba)
    if not run.satisfiable:
        settings.info(f"no accepting run: {run.reason}")
        sys.exit(1)
    prefix = run.cycle[0].time
    settings.info(f"run found: prefix {float(prefix):g} s + period {float(run.period):g} s = "
                  f"{run.extra['duration']} s (product: {run.extra['product']['nodes']} nodes built)")


@command(cli, "abstract")
@click.argument("mission", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("-o", "--output", default="-", show_default=True, help="WTS file to write (- = stdout).")
@click.option("--workers", type=int, default=None, help="Local worker processes (default: number of CPUs).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the pairs on an existing Dask distributed cluster (tcp://HOST:PORT).")
@click.option("--cache", "cache_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of per-pair results; unchanged pairs are not simulated again.")
@click.option("--pairs", default=None, metavar="A:B,...", help="Only these ordered pairs.")
def abstract_command(settings, mission, output, workers, scheduler, cache_dir, pairs):
    """Simulate the tube-NMPC closed loop for every ordered pair of regions; write the WTS.

    Exit status 0: WTS written; 1: mission infeasible (errors of `tubeplan check`); 2: malformed input.
    """
    from tubeplan.abstract import abstract_file

    doc = abstract_file(mission, output, workers=workers, scheduler=scheduler, cache_dir=cache_dir,
                        pairs=pairs, progress=settings.show_progress)
    st = doc["stats"]
    settings.info(f"{len(doc['transitions'])} transitions, {len(doc['rejected'])} rejected "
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
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the Monte Carlo disturbances.")
@click.option("--formula", default=None, help="MITL formula; overrides the run's own.")
def execute_command(settings, mission, run, output, plots, plot_format, cycles, trials, seed, formula):
    """Replay RUN through the controller on the uncertain system of MISSION and check the formula.

    Exit status 0: satisfied (on the realised timed run and on the sampled trajectory); 1: violated;
    2: malformed input. A short summary goes to stderr, the report (JSON) to stdout or -o.
    """
    from tubeplan.pipeline import execute_file

    update, close = _progress_bar(settings, "execute")
    try:
        ex = execute_file(mission, run, output, plots=plots, plot_format=plot_format, cycles=cycles,
                          trials=trials, seed=seed, formula=formula, progress=update)
    finally:
        close()
    settings.info(ex.summary())
    sys.exit(0 if ex.satisfied else 1)


@command(cli, "run")
@click.argument("mission", type=click.Path(dir_okay=False))
@click.option("--out", "out", type=click.Path(file_okay=False), required=True,
              help="Folder for wts.json, run.json, report.json, plots/ and the pair cache.")
@click.option("--workers", type=int, default=None, help="Local worker processes for abstract.")
@click.option("--scheduler", default=None, metavar="ADDRESS", help="Dask scheduler for abstract.")
@click.option("--plot-format", default="png", show_default=True, help="png, svg or pdf.")
@click.option("--trials", type=int, default=0, show_default=True, help="Trials under adversarial and random disturbances in execute.")
@click.option("--seed", type=int, default=0, show_default=True)
def run_command(settings, mission, out, workers, scheduler, plot_format, trials, seed):
    """Check, abstract, synth and execute MISSION in one go, writing everything under --out.

    Exit status: that of the first failing stage, else 0.
    """
    from tubeplan.pipeline import run_mission

    result = run_mission(mission, out, workers=workers, scheduler=scheduler, plot_format=plot_format,
                         trials=trials, seed=seed, progress=settings.show_progress, say=settings.info)
    if result.status:
        click.echo(result.message, err=True)
    else:
        settings.info(result.message)
    times = ", ".join(f"{k} {v:.1f} s" for k, v in result.seconds.items())
    settings.info(f"stages: {times}")
    sys.exit(result.status)


@command(cli, "evaluate")
@click.argument("run", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("--formula", default=None, metavar="TEXT", help="Formula to check (default: the run's own).")
def evaluate_command(settings, run, formula):
    """Check the timed run in RUN (- for stdin) against a formula with the reference evaluator.

    Prints "satisfied" or "violated: CONJUNCT: why" on stdout. Exit status 0: satisfied;
    1: violated; 2: malformed input (including a run file that holds no run).
    """
    from tubeplan.evaluator import evaluate_run
    from tubeplan.formats import load_run

    verdict = evaluate_run(load_run(run), formula)
    click.echo(str(verdict))
    sys.exit(0 if verdict.satisfied else 1)
