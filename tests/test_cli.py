"""The `teleop` command as a user runs it: real processes, real files."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from teleop.mcap_log import info


def read_rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def teleop(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "teleop.cli", *args], capture_output=True, text=True, timeout=300, cwd=cwd
    )


def test_sim_writes_mcap_summary_and_plot(tmp_path):
    """One run leaves an MCAP with the four streams, a JSON summary and a figure."""
    r = teleop("sim", "--controller", "smc", "--env", "soft", "--duration", "2", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "smc_soft.json").read_text())
    assert summary["metrics"]["verdict"] in ("stable", "marginal", "unstable")
    assert summary["metrics"]["fuzzy_share"] == ""  # not an AFLC
    topics = info(tmp_path / "smc_soft.mcap")["topics"]
    assert topics["m2s/sent"]["count"] == 2000 and topics["s2m/delivered"]["count"] == 1750
    assert (tmp_path / "smc_soft.png").stat().st_size > 10_000


def test_sim_on_a_stiffness_schedule_reports_each_stretch_with_the_adaptation_over_it(tmp_path):
    """free, then soft from 1 s, then hard from 2 s: one row per stretch, with its wall and the slave's approximator
    (aflcp's centres start at 0, so their norm can only have grown by the end)."""
    r = teleop("sim", "--controller", "aflcp", "--env", "free", "--duration", "3", "--set", "human.kind=hand",
               "--set", "env.schedule_times_s=[1,2]", "--set", "env.schedule_stiffness_nm_per_rad=[1.8,18]",
               "--out", str(tmp_path))  # fmt: skip
    assert r.returncode == 0, r.stderr
    stages = json.loads((tmp_path / "aflcp_free.json").read_text())["stages"]
    assert [(s["start_s"], s["end_s"], s["stiffness_nm_per_rad"]) for s in stages] == [
        (0.0, 1.0, 0.0), (1.0, 2.0, 1.8), (2.0, 3.0, 18.0)
    ]  # fmt: skip
    assert all(s["theta_norm_end"] > 0.0 and s["fuzzy_rms_nm"] > 0.0 for s in stages)
    assert "| from s | to s | k N·m/rad |" in r.stdout


@pytest.fixture(scope="module")
def compared(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """One short `teleop compare` (every column, both operators), read by the tests below."""
    out = tmp_path_factory.mktemp("compare")
    return teleop("compare", "--duration", "4", "--no-plots", "--quiet", "--out", str(out)), out


def test_compare_prints_and_writes_every_cell(compared):
    """Every controller x environment cell, plus PD without delay, with the CSV columns the issue lists."""
    r, out = compared
    assert r.returncode == 0, r.stderr
    rows = read_rows(out / "compare.csv")
    cells = {(row["controller"], row["environment"], row["note"]) for row in rows}
    for c in ("pd", "wave", "wave_matched", "smc", "aflc1", "aflc2", "tdpa", "aflcp", "aflcp_damped"):
        for e in ("free", "hard", "soft"):
            assert (c, e, "thesis input") in cells
            assert (c, e, "hand") in cells  # the same cell with the hand operator
    assert ("pd", "free", "no delay") in cells
    for col in (
        "controller",
        "environment",
        "delay_s",
        "stable",
        "position_rms_rad",
        "position_max_rad",
        "force_rms_nm",
        "force_max_nm",
        "position_grade",
        "force_grade",
        "contact_s",
        "human_amplitude_nm",
        "us_per_step",
    ):
        assert col in rows[0]
    assert "computational simplicity" in r.stdout


def test_a_contact_cell_without_contact_is_graded_no_contact_and_rerun_raised(compared):
    """A wall never touched has not tested force tracking; a raised-input row reports contact."""
    r, out = compared
    rows = read_rows(out / "compare.csv")
    for row in rows:
        if row["environment"] != "free" and float(row["contact_s"]) == 0 and row["stable"] == "true":
            assert row["force_grade"] == "no contact"
            if row["operator"] == "hand":  # the raised reruns are the torque source's; a hand row stands alone
                continue
            raised = [
                x
                for x in rows
                if x["controller"] == row["controller"]
                and x["environment"] == row["environment"]
                and x["note"].startswith("raised")
            ]
            assert raised and float(raised[0]["human_amplitude_nm"]) > float(row["human_amplitude_nm"])
    assert r.returncode == 0


def test_user_mistakes_get_one_clear_line_not_a_traceback(tmp_path):
    """A misspelt parameter or a missing file is reported plainly with exit code 2."""
    r = teleop("sim", "--set", "controller.k9=1", "--out", str(tmp_path))
    assert r.returncode == 2 and "k9" in r.stderr and "Traceback" not in r.stderr
    r = teleop("info", str(tmp_path / "missing.mcap"))
    assert r.returncode == 2 and "no such file" in r.stderr
