"""The figures of an execution by name, and their writing to files.

Every figure function takes an :class:`tubeplan.stages.execute.Execution` and returns a
:class:`matplotlib.figure.Figure` built without pyplot (no global state, nothing shown):
the workspace and the tube zoom (:mod:`~tubeplan.report.workspace`), the errors, velocities,
inputs and a 1-D position over time (:mod:`~tubeplan.report.series`), the timeline
(:mod:`~tubeplan.report.timeline`) and the Monte Carlo trials (:mod:`~tubeplan.report.montecarlo`).
:func:`save_figures` writes those that apply (:func:`tubeplan.report.figures.drawn_figures`).
"""
from __future__ import annotations

import io
import logging
from pathlib import Path
from typing import Optional

from tubeplan.core.errors import OutputError
from tubeplan.core.outputs import open_output
from tubeplan.report.figures import drawn_figures
from tubeplan.report.montecarlo import trials_figure
from tubeplan.report.series import errors_figure, inputs_figure, position_figure, velocities_figure
from tubeplan.report.timeline import timeline_figure
from tubeplan.report.workspace import tube_zoom_figure, workspace_figure
from tubeplan.stages.execute import Execution

__all__ = ["FIGURES", "save_figures"]

log = logging.getLogger(__name__)

#: Each figure's function, by name, in the order they are written.
FIGURES = {
    "workspace": workspace_figure,
    "errors": errors_figure,
    "velocities": velocities_figure,
    "inputs": inputs_figure,
    "tube": tube_zoom_figure,
    "timeline": timeline_figure,
    "position": position_figure,
    "trials": trials_figure,
}


def save_figures(ex: Execution, folder, fmt: str = "png", on_error=None, images: Optional[dict] = None) -> list:
    """Write every figure as ``<folder>/<name>.<fmt>``; return the paths written.

    With a one-coordinate position there is no plane: the ``PLANE_FIGURES`` are not written; the
    ``TRIAL_FIGURES`` only with Monte Carlo trials (:func:`~tubeplan.report.figures.drawn_figures`).
    Each file is written as :func:`tubeplan.core.outputs.open_output` writes (a temporary file of
    its own, then renamed; a device in place). Without ``on_error`` the first figure that cannot be
    drawn or written raises; with it, ``on_error(message)`` is called instead and the others are
    still written (a figure is a by-product: it must not cost the report). ``images``, when given,
    receives each written figure's bytes by name, so that a page can embed them without reading the
    files back.
    """
    folder = Path(folder)

    def failed(message: str, error: OutputError):
        if on_error is None:
            raise error
        log.debug(message, exc_info=True)
        on_error(message)

    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        message = f"figures not written: cannot create the folder {folder}: {exc.strerror or exc}"
        failed(message, OutputError(f"cannot create the figures folder {folder}: {exc.strerror or exc}"))
        return []
    paths = []
    for name in drawn_figures(ex):
        make = FIGURES[name]
        path = folder / f"{name}.{fmt}"
        try:
            buf = io.BytesIO()
            make(ex).savefig(buf, dpi=130, format=fmt)
            with open_output(path, binary=True) as fh:
                fh.write(buf.getvalue())
        except OutputError as exc:
            failed(f"figure {name} not written: {exc}", exc)
            continue
        except Exception as exc:  # matplotlib refusing to draw something: that figure is lost, not the rest
            failed(f"figure {name} not drawn: {type(exc).__name__}: {exc}",
                   OutputError(f"{path}: cannot draw the figure: {type(exc).__name__}: {exc}"))
            continue
        paths.append(path)
        if images is not None:
            images[name] = buf.getvalue()
    return paths
