"""Issue 11: the comparison's extra columns (wave variables matched, aflcp with a damped master) and its rows with
the hand operator."""

from __future__ import annotations

import numpy as np

from common.evaluation import with_probes
from common.params import AFLCPParams, HumanParams, WaveParams
from common.simulator import simulate
from teleop import experiments as ex

DURATION_S = 1.0


def test_hand_cells_run_with_the_hand_impedance_operator() -> None:
    """A hand row is graded on a run whose operator torque follows the master's motion (k_h, b_h of the hand)."""
    hand = ex.hand_cells("aflcp", 0.25)
    setup = ex.batch_setup("aflcp", hand, DURATION_S, 1e-3)
    assert setup.human.kind == "hand"
    np.testing.assert_array_equal(setup.human.hand_stiffness_nm_per_rad, [HumanParams().hand_stiffness_nm_per_rad] * 3)


def test_a_torque_source_cell_beside_hand_cells_feels_the_thesis_torque_exactly() -> None:
    """Both operators share one batch: the torque-source cell's hand has no impedance and intends the
    thesis's torque, so its run is the one it has in a batch of torque-source cells alone, bit for bit."""
    torque = [ex.Cell("hard", 0.25, 0.5, "thesis input")]
    mixed, mixed_trace = ex.run_cells(ex.COLUMNS["aflc1"], torque + ex.hand_cells("aflc1", 0.25), DURATION_S, 1e-3)
    alone, alone_trace = ex.run_cells(ex.COLUMNS["aflc1"], torque, DURATION_S, 1e-3)
    for name in ("tau_h", "q_m", "q_s", "tau_e"):
        np.testing.assert_array_equal(mixed_trace.signals[name][:, 0], alone_trace.signals[name][:, 0])
    assert mixed[0]["verdict"] == alone[0]["verdict"] and mixed[0]["position_rel"] == alone[0]["position_rel"]
    assert mixed[1]["operator"] == "hand" and alone[0]["operator"] == "torque"


def test_the_matched_wave_column_simulates_wave_variables_with_the_matching_damper() -> None:
    """Its figures are those of `wave` with matching="impedance", and differ from `wave`'s."""
    cells = [ex.Cell("hard", 0.25, 2.5, "thesis input")]
    rows, matched_trace = ex.run_cells(ex.COLUMNS["wave_matched"], cells, DURATION_S, 1e-3)
    plain, plain_trace = ex.run_cells(ex.COLUMNS["wave"], cells, DURATION_S, 1e-3)
    matched = WaveParams(matching="impedance")
    direct = with_probes(ex.batch_setup("wave", cells, DURATION_S, 1e-3, matched))
    with np.errstate(all="ignore"):
        expected = simulate(direct)
    assert rows[0]["controller"] == "wave_matched"
    np.testing.assert_array_equal(matched_trace.signals["q_s"], expected.signals["q_s"])
    assert not np.array_equal(matched_trace.signals["q_s"], plain_trace.signals["q_s"])
    assert rows[0]["position_rel"] != plain[0]["position_rel"]


def test_the_damped_aflcp_column_is_aflcp_with_its_master_damper_and_faster_surface() -> None:
    """One parameter set for every cell: aflcp's own preset with Lambda and b_m raised, nothing else."""
    column = ex.COLUMNS["aflcp_damped"]
    assert column.controller == "aflcp"
    assert column.params == AFLCPParams(lam=20.0, master_damping_nms_per_rad=0.185)


def test_a_damped_master_funds_the_slave_so_it_follows_closer_on_the_soft_wall() -> None:
    """The operator pushes through b_m q_m': energy into the master port that the slave's passivity
    controller may then give out, so the slave is held back less than with aflcp's light damper."""
    cells = [ex.Cell("soft", 0.25, 0.5, "thesis input")]
    damped, _ = ex.run_cells(ex.COLUMNS["aflcp_damped"], cells, 3.0, 1e-3)
    light, _ = ex.run_cells(ex.COLUMNS["aflcp"], cells, 3.0, 1e-3)
    assert damped[0]["controller"] == "aflcp_damped"
    ratio = damped[0]["position_rel"] / light[0]["position_rel"]
    assert ratio < 0.5, (damped[0]["position_rel"], light[0]["position_rel"])


def test_a_sweep_of_a_column_runs_the_columns_parameters() -> None:
    """`teleop sweep --controllers aflcp_damped` maps the column, not the scheme's preset: its slave, funded
    by the damped master, follows closer."""
    job = ex.SweepJob("aflcp_damped", (0.25,), (1.8,), 1.0, 1e-3)
    damped = ex.run_sweep_job(job)
    preset = ex.run_sweep_job(ex.SweepJob("aflcp", (0.25,), (1.8,), 1.0, 1e-3))
    assert damped[0]["controller"] == "aflcp_damped"
    assert damped[0]["position_rel"] < 0.5 * preset[0]["position_rel"], (damped[0], preset[0])
