"""Issue 10, item 7: every user mistake is one line on stderr and exit 2, checked before any process starts.

Each command runs as a user runs it (a real process); each must fail fast (well under the seconds a live
run takes to start), with exactly one line and no traceback, and start nothing: no run directory.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common import param_check
from common.params import AFLCParams, FuzzyParams, PlantParams, SimParams

FAST_S = 15.0  # a python start and an import of the package, on a loaded machine; a live run takes longer


def teleop(*args: str) -> tuple[int, str, str, float]:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "teleop.cli", *args], capture_output=True, text=True, timeout=60)
    return r.returncode, r.stdout, r.stderr, time.monotonic() - t0


MISTAKES = [
    ("sim", "--set", "controller.lam=abc"),
    ("sim", "--set", "controller.lam=nan"),
    ("sim", "--set", "controller.lam=NaN"),
    ("sim", "--set", "plant.mass_kg=-0.1"),
    ("sim", "--set", "controller.precaution=1"),
    ("sim", "--delay", "nan"),
    ("sim", "--duration", "0"),
    ("up", "--delay", "-1"),
    ("up", "--delay", "nan"),
    ("up", "--duration", "0"),
    ("up", "--set", "controller.lam=abc"),
    ("up", "--set", "sim.period_s=Infinity"),
    ("up", "--spin", "-1"),
    ("master", "--delay", "nan"),
    ("slave", "--set", "controller.lam=abc"),
    ("compare", "--duration", "nan"),
    ("compare", "--controllers", "nope"),
    ("sim", "--set", "master_plant.attached_inertia_kgm2=-1"),
    ("sim", "--set", "human.hand_stiffness_nm_per_rad=-2"),
    ("sweep", "--workers", "0"),
    ("sweep", "--controllers", "nope"),
    ("sweep", "--frequency-map", "--operator", "hand"),
    ("relay", "--session", "x", "--max-future", "nan"),
]


@pytest.mark.parametrize("argv", MISTAKES, ids=[" ".join(a) for a in MISTAKES])
def test_a_bad_value_is_one_line_and_exit_2_before_anything_starts(argv: tuple[str, ...], tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc, stdout, stderr, took = teleop(*argv, "--out", str(out)) if argv[0] != "relay" else teleop(*argv)
    assert rc == 2, (stdout, stderr)
    assert stderr.count("\n") == 1 and "Traceback" not in stderr, stderr
    assert took < FAST_S
    assert not out.exists()  # no process started, nothing written


@pytest.mark.parametrize("verb", ["estop", "view"])
def test_a_run_directory_that_is_not_one_is_one_line_and_exit_2(verb: str, tmp_path: Path) -> None:
    """`--run DIR` without `teleop up`'s access file: said at once, nothing opened."""
    rc, stdout, stderr, took = teleop(verb, "--run", str(tmp_path / "no-run"))
    assert rc == 2, (stdout, stderr)
    assert stderr.count("\n") == 1 and "connect.json" in stderr, stderr
    assert took < FAST_S


def test_a_relay_port_in_use_is_refused_before_the_run(tmp_path: Path) -> None:
    """Two runs can never share a relay port by accident: the second one is refused at once."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc, stdout, stderr, _ = teleop("up", "--port", str(port), "--out", str(tmp_path / "run"))
        assert rc == 2 and "Address already in use" in stderr and stderr.count("\n") == 1, stderr
        assert stdout == ""
        rc, _, stderr, _ = teleop("relay", "--session", "x", "--listen", f"tcp/127.0.0.1:{port}")
        assert rc == 2 and stderr.count("\n") == 1, stderr


@pytest.mark.parametrize(
    "params, field",
    [
        (AFLCParams(lam="abc"), "lam"),  # type: ignore[arg-type]
        (AFLCParams(lam=float("nan")), "lam"),
        (AFLCParams(lam=float("inf")), "lam"),  # inf means "off" only where the field says so
        (FuzzyParams(gamma=-float("inf")), "gamma"),
        (FuzzyParams(gamma=float("nan")), "gamma"),
        (PlantParams(length_m=0.0), "length_m"),
        (SimParams(delay_s=-0.1), "delay_s"),
        (SimParams(plant_substeps=0), "plant_substeps"),
    ],
)
def test_the_parameter_validator_names_the_field(params: object, field: str) -> None:
    with pytest.raises(ValueError, match=rf"^x\.{field} must be"):
        param_check.check(params, "x")


def test_the_thesis_defaults_pass_the_validator() -> None:
    for p in (AFLCParams(), PlantParams(), SimParams()):
        param_check.check(p)


def test_adaptation_can_be_switched_off_from_the_command_line(tmp_path: Path) -> None:
    """Gamma = inf is appendix C's law with no adaptation (FuzzyParams): `--set fuzzy.gamma=inf` is a setting that
    the run takes and records, not a mistake."""
    out = tmp_path / "off"
    rc, _, stderr, _ = teleop("sim", "--controller", "aflcp", "--duration", "1", "--set", "fuzzy.gamma=inf",
                              "--out", str(out))  # fmt: skip
    assert rc == 0, stderr
    config = json.loads((out / "aflcp_hard.json").read_text())["config"]
    assert config["controller_params"]["fuzzy"]["gamma"] == float("inf")
