"""Start-up: align and uniform-weight laplace run on numpy alone.

A shell pipeline calling ``laptraj edit`` once per file pays the imports
every time, so the stages that need only numpy must not load scipy (or
anything heavier). Checked in a fresh interpreter, which records the
modules loaded by the whole command.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("scipy", "toppra", "matplotlib", "pyarrow", "dask", "clarabel", "rosbags", "numpy.ma")

#: The command's own exit ends the process without tearing the interpreter down,
#: after the atexit handlers: the probe reports from one.
PROBE = """
import atexit, json, sys
from laptraj_cli.main import main
sys.argv = ["laptraj", *{args!r}]
def report():
    heavy = sorted(m for m in sys.modules if m.split(".")[0] in {heavy!r} or m in {heavy!r})
    sys.stderr.write(json.dumps({{"heavy": heavy}}) + "\\n")
atexit.register(report)
main()
"""


def loaded(args, cwd, probe=PROBE, heavy=HEAVY) -> dict:
    """The exit status as ``"code"`` and what ``probe`` (the command run with an
    atexit report, a template taking ``args`` and ``heavy``) reports on its last line."""
    probe = probe.format(args=list(args), heavy=heavy)
    done = subprocess.run([sys.executable, "-c", probe], cwd=cwd, capture_output=True,
                          text=True, check=False, timeout=120)
    return {"code": done.returncode, **json.loads(done.stderr.strip().splitlines()[-1])}


def test_edit_align_laplace_loads_no_scipy(tmp_path):
    out = tmp_path / "out.csv"
    result = loaded(["edit", str(ROOT / "samples" / "jshape.csv"), "-c",
                     str(ROOT / "samples" / "jshape.constraints.yaml"),
                     "--stages", "align,laplace", "-o", str(out)], tmp_path)
    assert result["code"] == 0
    assert result["heavy"] == []
    edited = np.loadtxt(out, delimiter=",", skiprows=1, comments="#")
    assert edited.shape[0] == 1000 and np.all(np.isfinite(edited))


def test_soft_and_free_ends_load_no_scipy_but_scale_weights_do(tmp_path):
    base = ["edit", str(ROOT / "samples" / "jshape.csv"), "-c",
            str(ROOT / "samples" / "jshape.constraints.yaml"), "--stages", "laplace"]
    soft = loaded([*base, "--soft", "--omega", "10", "--ends", "free", "-o",
                   str(tmp_path / "a.csv")], tmp_path)
    assert soft["code"] == 0 and soft["heavy"] == []
    # Scale-dependent weights take the banded solve (scipy's LAPACK): the
    # probe sees the import, so it would also see one on the paths above.
    scale = loaded([*base, "--weights", "scale", "-o", str(tmp_path / "b.csv")], tmp_path)
    assert scale["code"] == 0 and "scipy.linalg" in scale["heavy"]


#: laptraj modules that ``edit --stages align,laplace`` has no use for: the ARAP
#: solvers, the timing code, the orientation code and the incremental editor.
DEFERRED = ("laptraj.solvers.arap", "laptraj.retime", "laptraj.orientation", "laptraj.editor")

DEFERRED_PROBE = PROBE.replace(
    "heavy = sorted(m for m in sys.modules if m.split(\".\")[0] in {heavy!r} or m in {heavy!r})",
    "heavy = sorted(m for m in sys.modules if any(m == d or m.startswith(d + '.') "
    "for d in {heavy!r}))")


def test_edit_align_laplace_loads_only_what_it_runs(tmp_path):
    result = loaded(["edit", str(ROOT / "samples" / "jshape.csv"), "-c",
                     str(ROOT / "samples" / "jshape.constraints.yaml"), "--stages",
                     "align,laplace", "-o", str(tmp_path / "out.csv")], tmp_path,
                    DEFERRED_PROBE, DEFERRED)
    assert result == {"code": 0, "heavy": []}


SCIPY_PROBE = PROBE.replace(
    "heavy = sorted(m for m in sys.modules if m.split(\".\")[0] in {heavy!r} or m in {heavy!r})",
    "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'clarabel') "
    "or m == 'numpy.ma' or m.startswith('numpy.ma.'))")


def test_obstacle_edit_loads_scipys_lapack_module_alone(tmp_path):
    # Obstacles and a tolerance ball (the active set on the banded LU): of scipy only its
    # compiled LAPACK module, not the package (its __init__, scipy.linalg, scipy.sparse)
    # nor its BLAS module; no numpy.ma (np.unique's first call imports it); no Clarabel.
    result = loaded(["edit", str(ROOT / "samples" / "jshape.csv"), "-c",
                     str(ROOT / "samples" / "jshape.obstacles.yaml"), "--stages",
                     "align,laplace", "-o", str(tmp_path / "out.csv")], tmp_path,
                    SCIPY_PROBE, ())
    assert result == {"code": 0, "heavy": ["scipy.linalg._flapack"]}


def test_stage_choices_named_for_start_up_match_the_solvers():
    from laptraj.retime import BOUNDARIES, METHODS
    from laptraj.solvers.arap import METHODS as ARAP_METHODS
    from laptraj.stages import arap, retime

    assert retime.METHODS == METHODS and retime.BOUNDARIES == BOUNDARIES
    assert arap.METHODS == ARAP_METHODS


RECORDS_PROBE = """
import atexit, dataclasses, json, sys
from laptraj_cli.main import main
sys.argv = ["laptraj", *{args!r}]
atexit.register(lambda: report())
def report():
    compiled = sorted(
        f"{{name}}.{{cls.__qualname__}}" for name, module in list(sys.modules.items())
        if name.split(".")[0] in ("laptraj", "laptraj_cli")
        for cls in vars(module).values()
        if isinstance(cls, type) and dataclasses.is_dataclass(cls) and cls.__module__ == name
        and not cls.__init__.__code__.co_filename.endswith("_records.py"))
    sys.stderr.write(json.dumps({{"compiled": compiled,
                                 "difflib": "difflib" in sys.modules}}) + "\\n")
main()
"""


@pytest.mark.parametrize("constraints", ["jshape.constraints.yaml", "jshape.obstacles.yaml"])
def test_edit_defines_its_classes_without_compiling_methods(tmp_path, constraints):
    # The dataclasses the command loads are laptraj._records records (methods
    # shared, not compiled from source at import), and its short options (-c,
    # -o) are matched without click's spelling suggestions (difflib); with
    # obstacles and a tolerance too (the convex problem's and the active set's).
    result = loaded(["edit", str(ROOT / "samples" / "jshape.csv"), "-c",
                     str(ROOT / "samples" / constraints), "--stages", "align,laplace",
                     "-o", str(tmp_path / "out.csv")], tmp_path, RECORDS_PROBE)
    assert result == {"code": 0, "compiled": [], "difflib": False}


EXIT_PROBE = """
import atexit, sys, threading, time
from laptraj_cli.main import exit_now
atexit.register(lambda: sys.stdout.write(" handler"))
sys.stdout.write("pending")
if {thread!r}:
    def late():
        time.sleep(0.2)
        sys.stdout.write(" thread")
    threading.Thread(target=late).start()
exit_now({code!r})
"""


@pytest.mark.parametrize(("code", "status", "stderr"), [
    (None, 0, ""), (0, 0, ""), (3, 3, ""), (True, 1, ""), (257, 1, ""), (-1, 255, ""),
    ("Error: stop", 1, "Error: stop\n")])
def test_exit_ends_as_sys_exit_would(code, status, stderr):
    # Without tearing the interpreter down, but with the exit status, the message,
    # the atexit handlers and the flushed output of sys.exit.
    done = subprocess.run([sys.executable, "-c", EXIT_PROBE.format(code=code, thread=False)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert (done.returncode, done.stdout, done.stderr) == (status, "pending handler", stderr)


def test_exit_waits_for_a_running_thread():
    done = subprocess.run([sys.executable, "-c", EXIT_PROBE.format(code=0, thread=True)],
                          capture_output=True, text=True, timeout=60, check=False)
    assert (done.returncode, done.stdout) == (0, "pending thread handler")
