"""New mission files: a commented template, or a copy of one of the example missions.

The examples are the missions of the source tree's ``missions/`` folder; an installed wheel
carries them inside the package (``tubeplan/examples``), a source checkout or an editable install
reads them from ``missions/`` beside the package.
"""
from __future__ import annotations

import os
import stat
from importlib import resources
from pathlib import Path

from tubeplan.core.errors import InputError, OutputError
from tubeplan.core.outputs import write_text_atomic

__all__ = ["TEMPLATE", "example_names", "example_text", "example_description", "write_mission"]

TEMPLATE = """\
# yaml-language-server: $schema=mission.schema.json
# A tubeplan mission (`tubeplan schema mission > mission.schema.json` writes the schema named above,
# for editors). Check it with `tubeplan check FILE`, plan and replay it with `tubeplan run FILE --out DIR`.
tubeplan: 1                       # the mission format version
name: my-mission                  # default: the file name without its extension
description: Reach the goal within 20 s, never entering the pond

# The box the robot's position stays in (lower and upper corner, one number per coordinate).
workspace: {lower: [-4, -4], upper: [4, 4]}

robot:
  radius: 0.1                     # the robot is the ball B(chi, radius) around its position chi
  initial: {position: [-2, 0]}    # velocity: [0, 0] is the default

# chi' = v, v' = f(chi, v, u) + d: a double integrator with damping. The names declared here are the
# variables of the expressions (+ - * / ^, sin cos exp sqrt tanh abs min max atan2 ..., pi).
dynamics:
  position: [x, y]                # their number n is the dimension (here 2)
  velocity: [vx, vy]
  input: [ux, uy]
  f: [ux - 0.5*vx, uy - 0.5*vy]   # one expression per velocity coordinate
  disturbance: [0.05*sin(2*t), 0.05*cos(3*t)]   # the real d that execute applies; t is the time
  disturbance_bound: 0.075        # d~ with |d| <= d~: the tube must hold for every such d

# Boxes the velocity and the input must stay in.
constraints:
  velocity: {lower: [-2, -2], upper: [2, 2]}
  input: {lower: [-1.5, -1.5], upper: [1.5, 1.5]}

# Optional. Lemma 1's bounds, proven by interval arithmetic when absent:
# bounds: {lipschitz: 0.5, J_lower: 1}
# Optional. How the tube is found; the default, auto, takes the LMI tube when it is certified, else Lemma 1's:
# tube: {mode: auto}                   # or {mode: lmi, max_gain: 50}, {mode: lemma, k: auto, rho: auto},
#                                      # or {mode: given, k: 3.5, e_radius: 0.1, v_radius: 0.2}

# The finite-horizon optimal control problem solved at every sampling time.
nmpc:
  sampling_time: 0.1              # h, seconds
  horizon: 1.5                    # T, a whole number of sampling times
  Q: [1, 1, 0.5, 0.5]             # state weight: a diagonal (2n numbers) or 2n rows; default identity
  R: [0.5, 0.5]                   # input weight: a diagonal (n numbers) or n rows; default identity
  P: auto                         # terminal weight; auto: from the linearisation at the target
  # terminal: soft                # soft (default: penalised slack) or hard
  # solver: auto                  # auto (default), ipopt or fatrop
  # max_transition_time: 30       # seconds a transition may take (default 30)

# Optional. dwell: duration of stay self-loops, so that a plan can wait in a region (null: none);
# skip_labels: regions carrying one of these labels are never planned to.
# abstraction: {dwell: 1.0, skip_labels: []}

# Balls that do not overlap, inside the workspace. labels are the propositions true in a region.
# The robot starts in the region that holds its initial ball (or say initial_region: start).
regions:
  - {id: start, center: [-2, 0], radius: 0.5, labels: []}
  - {id: pond,  center: [0, 0.3], radius: 0.6, labels: [obs]}
  - {id: goal,  center: [2, 0],  radius: 0.5, labels: [goal]}

# The task, in MITL: never in the pond, and in the goal within 20 s.
specification: "G !obs & F[0,20] goal"

# Optional. time_margin: seconds the robot may run late in all, leg by leg, with the task still met;
# synth returns the least plan that keeps it (check warns when a task with deadlines has none).
# planning: {time_margin: 1.0}
"""


def _examples_folder():
    packaged = resources.files("tubeplan").joinpath("examples")
    if packaged.is_dir():
        return packaged
    source = Path(__file__).resolve().parents[2] / "missions"
    if source.is_dir():
        return source
    raise FileNotFoundError("the example missions are neither in the package nor beside it")


def example_names() -> list:
    """The names of the example missions (file names without ``.yaml``), sorted."""
    return sorted(entry.name[:-len(".yaml")] for entry in _examples_folder().iterdir()
                  if entry.name.endswith(".yaml") and entry.is_file())


def example_text(name: str) -> str:
    """The text of the example mission ``name``; an unknown name is an :class:`InputError` (exit 2)."""
    names = example_names()
    if name not in names:
        raise InputError(f"unknown example {name!r}; known: {', '.join(names)}")
    return _examples_folder().joinpath(f"{name}.yaml").read_text(encoding="utf-8")


def example_description(text: str) -> str:
    """One line about a mission: its top-level ``description``, else its first comment line."""
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        data = None
    if isinstance(data, dict) and isinstance(data.get("description"), str) and data["description"].strip():
        return " ".join(data["description"].split())
    for line in text.splitlines():
        stripped = line.strip()
        if stripped.startswith("#") and not stripped.startswith("# yaml-language-server:"):
            comment = stripped.lstrip("#").strip()
            if comment:
                return comment
    return ""


_KINDS = {stat.S_IFLNK: "a symbolic link", stat.S_IFIFO: "a FIFO", stat.S_IFSOCK: "a socket",
          stat.S_IFCHR: "a device", stat.S_IFBLK: "a device"}


def write_mission(path, text: str, force: bool = False) -> None:
    """Write the mission ``text`` to ``path`` atomically (``-``: stdout).

    Anything already at ``path`` (a file, a symlink even one that leads nowhere, a FIFO, a device) is
    kept, an :class:`OutputError` (exit status 2), unless ``force``: then it is written as ``-o``
    writes (a file replaced, a link's file, a FIFO or device written into). A folder is refused.
    """
    if str(path) == "-":
        write_text_atomic(path, text)
        return
    if str(path) == "":
        raise OutputError("an empty file name")
    try:
        entry = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):  # a folder on the way that is a file: said when written
        entry = None
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {exc.strerror or exc}") from None
    if entry is not None:
        if os.path.isdir(path):
            raise OutputError(f"{path}: is a folder, not a file to write")
        if not force:
            kind = _KINDS.get(stat.S_IFMT(entry.st_mode))
            raise OutputError(f"{path}: exists{f' ({kind})' if kind else ''}; --force overwrites it")
    write_text_atomic(path, text, exclusive=not force)
