"""``tubeplan execute`` and ``tubeplan run``: the file-level entry points of the last stages.

``run_mission`` chains check, abstract (with a cache under the output folder, so a second run
after a small edit recomputes only the pairs the edit affects), synth and execute, and writes
``check.json``, ``wts.json``, ``run.json``, ``report.json``, the figures under ``plots/`` and
``report.html`` (one self-contained page of it all, :mod:`tubeplan.report.htmlreport`).

A run is built in a staging folder inside the output folder and swapped in when it ends, however
it ends (a stage that fails, an error, Ctrl-C): every output it wrote replaces the previous run's,
and every output of the previous run that it did not write is removed, so the folder never mixes
two runs (a ``report.json`` saying SATISFIED next to the ``check.json`` of a run that stopped at
check). Each output is written whole (atomically) or not at all. The pair cache stays.
"""
from __future__ import annotations

import dataclasses
import errno
import fcntl
import logging
import os
import shutil
import stat
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from tubeplan.core.errors import InputError, OutputError, printable
from tubeplan.core.limits import MAX_REPLAY_STEPS
from tubeplan.core.outputs import ensure_writable, write_text_atomic
from tubeplan.model.formats import dumps, load_run, run_to_dict

__all__ = ["execute_file", "run_mission", "PipelineResult", "PLOT_FORMATS", "LOCK_NAME"]

log = logging.getLogger(__name__)

PLOT_FORMATS = ("png", "svg", "pdf")
#: What ``tubeplan run`` writes into its output folder (besides the pair cache ``cache/``).
RUN_OUTPUTS = ("check.json", "wts.json", "run.json", "report.json", "report.html", "plots")
STAGING_PREFIX = ".tubeplan-staging."
#: The file in the output folder of ``tubeplan run`` that the running run holds locked.
LOCK_NAME = ".tubeplan.lock"


def _plot_format(fmt: str) -> str:
    fmt = fmt.lower()
    if fmt not in PLOT_FORMATS:
        raise InputError(f"`plot_format` must be one of {', '.join(PLOT_FORMATS)}, got {fmt!r}")
    return fmt


def _figures(ex, folder, fmt: str, warn: Callable[[str], None]):
    """Draw the figures into ``folder``; the execution with those written as its ``figures``, and what
    failed in its ``plot_warnings`` (and through ``warn``): no figure is worth the report. Returns the
    execution and the figures' bytes by name, for the page."""
    from tubeplan.report.figures import figure_entry
    from tubeplan.report.plots import save_figures

    failures: list = []

    def failed(message: str) -> None:
        failures.append(message)
        warn(message)

    images: dict = {}
    paths = save_figures(ex, folder, fmt, on_error=failed, images=images)
    ex = dataclasses.replace(ex, figures=tuple(figure_entry(ex, Path(p).stem, p) for p in paths),
                             plot_warnings=(*ex.plot_warnings, *failures))
    return ex, images


def _html(ex, path, shown, warn: Callable[[str], None], *, images=None, wts=None):
    """Write ``report.html`` to ``path`` (``shown``: the path the report names); the execution with
    its ``html``, or with a warning in its ``plot_warnings`` (and through ``warn``) when the page
    cannot be written, like a figure. ``images``: the figures' bytes by name, as they were written."""
    from tubeplan.report.htmlreport import write_html

    failures = list(ex.plot_warnings)

    def failed(message: str) -> None:
        failures.append(message)
        warn(message)

    page = dataclasses.replace(ex, html=str(shown))
    try:
        write_html(page, path, images=images, wts=wts, warn=failed)
    except OutputError as exc:
        page = ex
        failed(f"report.html not written: {exc}")
    return dataclasses.replace(page, plot_warnings=tuple(failures))


def execute_file(mission_path, run_path, output="-", *, plots=None, plot_format="png", cycles=None,
                 trials=0, seed=0, formula=None, progress: Optional[Callable] = None, allow_mismatch: bool = False,
                 warn: Callable[[str], None] = log.warning, html=None, wts=None,
                 max_replay_steps: int = MAX_REPLAY_STEPS):
    """``tubeplan execute``: replay RUN on MISSION, write the report (and figures, and with ``html``
    the HTML page, with the abstraction's tables when the WTS file ``wts`` is given); return the
    Execution.

    A figure or page that cannot be drawn or written is a warning (``warn``, and the report's
    ``plot_warnings``).
    """
    from tubeplan.model.missionfile import load_mission
    from tubeplan.model.mitl import parse
    from tubeplan.stages.execute import execute_run

    fmt = _plot_format(plot_format)
    if cycles is not None and cycles < 1:
        raise InputError(f"`cycles` must be at least 1, got {cycles}")
    if trials < 0:
        raise InputError(f"`trials` must not be negative, got {trials}")
    mission = load_mission(mission_path)
    run = load_run(run_path)
    ensure_writable(output)
    wts_doc = None
    if html is not None:
        ensure_writable(html)
        if wts is not None:
            from tubeplan.model.formats import read_json, wts_from_dict

            wts_doc, _ = read_json(wts, "WTS")
            wts_from_dict(wts_doc, str(wts))  # a malformed WTS is refused before the replay
    elif wts is not None:
        raise InputError("`wts` is only read for `html`")
    parsed = parse(formula) if formula is not None else None  # a malformed --formula has its caret
    ex = execute_run(mission, run, formula=parsed, cycles=cycles, trials=trials, seed=seed,
                     progress=progress, allow_mismatch=allow_mismatch, max_replay_steps=max_replay_steps,
                     run_name="standard input" if str(run_path) == "-" else str(run_path))
    images = None
    if plots:
        ex, images = _figures(ex, plots, fmt, warn)
    if html is not None:
        ex = _html(ex, html, html, warn, images=images, wts=wts_doc)
    write_text_atomic(output, dumps(ex.to_dict()))
    return ex


@dataclass
class PipelineResult:
    """What ``tubeplan run`` did: the exit status, the stage that decided it, and timings."""

    status: int
    stage: str
    message: str
    seconds: dict = field(default_factory=dict)
    execution: object = None


#: The outputs of ``tubeplan run`` that are files (``plots`` is a folder).
RUN_FILES = tuple(name for name in RUN_OUTPUTS if name != "plots")

_KINDS = {stat.S_IFREG: "a file", stat.S_IFDIR: "a folder", stat.S_IFLNK: "a symbolic link", stat.S_IFIFO: "a FIFO",
          stat.S_IFSOCK: "a socket", stat.S_IFCHR: "a device", stat.S_IFBLK: "a device"}


def _kind(st: os.stat_result) -> str:
    return _KINDS.get(stat.S_IFMT(st.st_mode), "not a file")


def _lstat(path: Path) -> Optional[os.stat_result]:
    try:
        return os.lstat(path)
    except OSError:  # nothing there (the folder was just checked)
        return None


def _check_out(out: Path) -> None:
    """Refuse, before any work, an output folder ``out`` that a run could not write its outputs into.

    ``out`` may be missing (it is made), a folder or a link to one. In it, a name of one of the
    run's files (``check.json``, ...) may hold anything but a folder (it is replaced, a link too,
    never written through); the pair cache ``cache`` must be a folder (or a link to one) if it is
    there, and the lock file a file.
    """
    try:
        st = os.stat(out)
    except (FileNotFoundError, NotADirectoryError):
        if os.path.islink(out):
            raise OutputError(f"{out}: a symbolic link to a folder that does not exist") from None
        return  # made next (a file on the way is said then)
    except OSError as exc:  # a name too long, links that loop, a folder that may not be searched
        raise InputError(f"`out`: cannot create {out}: {exc.strerror or exc}") from None
    if not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{out}: is {_kind(st)}, not a folder")
    for name in RUN_FILES:
        entry = _lstat(out / name)
        if entry is not None and stat.S_ISDIR(entry.st_mode):
            raise OutputError(f"{out / name}: is a folder, not a file to write")
    cache = out / "cache"
    if os.path.lexists(cache):
        try:
            cst = os.stat(cache)
        except OSError as exc:
            raise OutputError(f"{cache}: cannot use the pair cache: {exc.strerror or exc}") from None
        if not stat.S_ISDIR(cst.st_mode):
            raise OutputError(f"{cache}: is {_kind(cst)}, not a folder for the pair cache")
    lock = _lstat(out / LOCK_NAME)
    if lock is not None and not stat.S_ISREG(lock.st_mode):
        raise OutputError(f"{out / LOCK_NAME}: is {_kind(lock)}, not the run's lock file; remove it")


def _make_folders(out: Path) -> list:
    """Make the folder ``out`` and the folders above it that are missing; return those made, innermost first."""
    missing = []
    p = out
    while not os.path.lexists(p) and p != p.parent:
        missing.append(p)
        p = p.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _remove_folders(missing)  # those made before the one that could not be
        raise InputError(f"`out`: cannot create {out}: {exc.strerror or exc}") from None
    return missing


def _remove_folders(folders: list) -> None:
    """Remove the empty ``folders``, innermost first, up to the first that cannot be (not empty, or gone)."""
    for folder in folders:
        if not os.path.lexists(folder):  # never made
            continue
        try:
            os.rmdir(folder)
        except OSError:
            break


@contextmanager
def _folder_lock(out: Path):
    """Hold the output folder ``out`` for one run; a second run into it meanwhile is refused.

    The lock is ``flock`` on ``out/.tubeplan.lock``: the kernel releases it when the run ends,
    however it ends, so a lock file left by a killed run blocks nothing. The lock file is never
    a link followed or a FIFO or device opened. Yields whether this run made the lock file.
    """
    path = out / LOCK_NAME
    flags = os.O_RDWR | os.O_CLOEXEC | os.O_NOFOLLOW | os.O_NONBLOCK
    made = False
    try:
        try:
            fd = os.open(path, flags | os.O_CREAT | os.O_EXCL, 0o666)
            made = True
        except FileExistsError:
            fd = os.open(path, flags)
    except OSError as exc:
        raise OutputError(f"{out}: cannot lock the folder: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):  # put there since it was checked
            raise OutputError(f"{path}: is {_kind(st)}, not the run's lock file; remove it")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):  # a file system without locks
                log.warning("warning: %s: cannot lock the folder (%s); runs into it are not kept apart",
                            printable(out), exc.strerror or exc)
            else:
                raise OutputError(f"{out}: another tubeplan run is writing into this folder") from None
        yield made
    finally:
        os.close(fd)


def run_mission(mission_path, out, *, workers=None, scheduler=None, plot_format="png", trials=0, seed=0,
                progress: bool = False, say: Callable[[str], None] = lambda s: None,
                warn: Callable[[str], None] = log.warning, max_pairs: int = 10_000,
                connect_timeout: float = 30.0, stall_timeout: float = 600.0,
                allow_unused_propositions: bool = False) -> PipelineResult:
    """``tubeplan run``: check, abstract, synth, execute, writing everything under ``out``.

    The mission is read, and ``out`` checked (:func:`_check_out`), before anything is made: a run
    refused (a malformed mission, an output folder it cannot use) leaves no folder or file behind.
    One run at a time writes into ``out`` (see :func:`_folder_lock`). ``report.json`` is written
    before the figures are drawn and again with their list, after ``report.html``; a figure (or
    page) that fails is a warning (``warn``, and the report's ``plot_warnings``), not a lost run.
    """
    from tubeplan.model.missionfile import load_mission

    fmt = _plot_format(plot_format)
    if trials < 0:
        raise InputError(f"`trials` must not be negative, got {trials}")
    if workers is not None and workers < 1:  # as abstract says it, but before the folder is made
        raise InputError(f"`workers` must be at least 1, got {workers}")
    if str(out) == "":
        raise InputError("`out`: an empty folder name (. is the current folder)")
    out = Path(out)
    t0 = time.perf_counter()
    mission = load_mission(mission_path)
    loaded = time.perf_counter() - t0
    _check_out(out)
    made = _make_folders(out)
    started = False
    try:
        with _folder_lock(out) as made_lock:
            try:
                for stale in out.glob(STAGING_PREFIX + "*"):  # left by a killed run: we hold the lock
                    shutil.rmtree(stale, ignore_errors=True)
                try:
                    staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
                except OSError as exc:
                    raise OutputError(f"{out}: cannot write into the folder: {exc.strerror or exc}") from None
            except BaseException:
                if made_lock:
                    _remove(out / LOCK_NAME)
                raise
            started = True
            try:
                return _run_stages(mission, staging, final=out, loaded=loaded, workers=workers,
                                   scheduler=scheduler, fmt=fmt, trials=trials, seed=seed, progress=progress,
                                   say=say, warn=warn, allow_unused=allow_unused_propositions,
                                   abstract_limits={"max_pairs": max_pairs, "connect_timeout": connect_timeout,
                                                    "stall_timeout": stall_timeout})
            finally:
                try:
                    _swap_in(staging, out)
                finally:
                    shutil.rmtree(staging, ignore_errors=True)
    except BaseException:
        if not started:  # refused before any stage: the folders this run made go again
            _remove_folders(made)
        raise


def _remove(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass


def _swap_in(staging: Path, out: Path) -> None:
    """Move this run's outputs from ``staging`` into ``out``; remove the previous run's others.

    Whatever holds the name of one of the files (a file, a link, a FIFO) is replaced, never written
    through; a folder there is left (:func:`_check_out` refused it before the run). A file that is
    replaced keeps its mode. An output that cannot be moved does not keep the others out.
    """
    failure = None
    for name in RUN_OUTPUTS:
        new, old = staging / name, out / name
        try:
            held = _lstat(old)
            is_folder = held is not None and stat.S_ISDIR(held.st_mode)
            if held is not None and not os.path.lexists(new):
                if not is_folder:
                    old.unlink()
                elif name == "plots":
                    shutil.rmtree(old)
            elif new.is_dir():
                if held is not None:
                    shutil.rmtree(old) if is_folder else old.unlink()
                os.replace(new, old)
            elif os.path.lexists(new):
                if held is not None and stat.S_ISREG(held.st_mode):
                    os.chmod(new, stat.S_IMODE(held.st_mode))
                os.replace(new, old)
        except OSError as exc:
            failure = failure or OutputError(f"{old}: cannot write: {exc.strerror or exc}")
    if failure is not None:
        raise failure


def _run_stages(mission, out: Path, *, final: Path, loaded: float, workers, scheduler, fmt, trials, seed, progress,
                say, warn, allow_unused: bool, abstract_limits: dict) -> PipelineResult:
    """The stages, writing into ``out`` (the staging folder); ``final`` is where the outputs will be.
    ``loaded``: the seconds reading the mission took (part of check's)."""
    from tubeplan.stages.abstract import abstract_mission, write_wts
    from tubeplan.stages.check import check_mission
    from tubeplan.stages.checkreport import check_errors_summary
    from tubeplan.stages.execute import execute_run
    from tubeplan.stages.synth import synthesize

    seconds = {}

    t0 = time.perf_counter()
    report = check_mission(mission)
    seconds["check"] = loaded + time.perf_counter() - t0
    write_text_atomic(out / "check.json", dumps(report.to_dict()))
    if report.errors:
        return PipelineResult(1, "check", printable(f"check: {check_errors_summary(report)} "
                                                    f"(all in {final / 'check.json'})"), seconds)
    unused = [w for w in mission.warnings if w.code == "unused-proposition"]
    if unused and not allow_unused:
        return PipelineResult(2, "check", printable(
            f"error: {unused[0]}; run stops before abstract (`allow_unused_propositions` goes on)"), seconds)
    say(f"check: ok ({len(report.warnings)} warning(s)) in {seconds['check']:.1f} s")

    t0 = time.perf_counter()
    wts = abstract_mission(mission, report.tube, workers=workers, scheduler=scheduler,
                                cache_dir=final / "cache", progress=progress, say=say, **abstract_limits)
    wts = write_wts(wts, out / "wts.json")  # with the sha256 of the file, which the run file records
    seconds["abstract"] = time.perf_counter() - t0
    st = wts.stats or {}
    say(f"abstract: {len(wts.transitions)} transitions, {len(wts.rejected)} rejected "
        f"({st['simulated']} simulated, {st['cached']} from cache) in {seconds['abstract']:.1f} s")

    t0 = time.perf_counter()
    result = synthesize(wts, mission.formula(), time_margin=mission.time_margin)
    write_text_atomic(out / "run.json", dumps(run_to_dict(result.run)))
    seconds["synth"] = time.perf_counter() - t0
    if not result.run.satisfiable:
        return PipelineResult(1, "synth", printable(f"synth: no accepting run: {result.run.reason}"), seconds)
    say(f"synth: run of prefix {float(result.run.cycle[0].time):g} s + period {float(result.run.period):g} s "
        f"in {seconds['synth']:.1f} s")

    t0 = time.perf_counter()
    ex = execute_run(mission, result.run, trials=trials, seed=seed)
    seconds["execute"] = time.perf_counter() - t0
    ex = dataclasses.replace(ex, stages_seconds={k: round(v, 3) for k, v in seconds.items()})
    write_text_atomic(out / "report.json", dumps(ex.to_dict()))  # first: whatever befalls the figures
    t0 = time.perf_counter()
    ex, images = _figures(ex, out / "plots", fmt, warn)
    figures = ex.figures or ()
    seconds["plots"] = time.perf_counter() - t0
    ex = dataclasses.replace(ex, figures=tuple(dataclasses.replace(f, path=str(final / Path(f.path).relative_to(out)))
                                               for f in figures),
                             stages_seconds={k: round(v, 3) for k, v in seconds.items()})
    ex = _html(ex, out / "report.html", final / "report.html", warn, images=images, wts=wts.to_dict())
    write_text_atomic(out / "report.json", dumps(ex.to_dict()))
    say(printable(f"execute: {'satisfied' if ex.satisfied else 'violated'} in {seconds['execute']:.1f} s; "
                  f"{len(ex.plots)} figure(s) in {final / 'plots'}"
                  + (f"; the report as a page: {ex.html}" if ex.html else "")))
    return PipelineResult(0 if ex.satisfied else 1, "execute", ex.summary(), seconds, ex)
