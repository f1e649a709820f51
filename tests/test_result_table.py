"""The printed result table: a value the twin cannot observe reads "unknown", never a number."""

import io

from hydrotwin.adapters.cli.commands.replay_cmd import print_result


def _summary(**over):
    act = {"leak_coeff_40c": 2.0e-12, "baseline_leak_coeff_40c": 1.0e-12, "payload_kg": 500.0,
           "eta_v": 0.9, "eta_m": 0.88, "eta_o": 0.792, "alarms": {}, "warnings": {}, "raised": []}
    act.update(over)
    return {"frames": 10, "samples": 5, "sim_time_s": 1.0, "wall_s": 0.1, "rejected": {},
            "t_start": 0.0, "actuators": {"node1": act}}


def _row(summary) -> list[str]:
    out = io.StringIO()
    print_result(summary, out)
    lines = out.getvalue().splitlines()
    i = next(i for i, line in enumerate(lines) if line.startswith("actuator"))
    row = lines[i + 1]
    return row.split()


def test_known_values_are_printed():
    assert _row(_summary())[1:7] == ["2.000e-12", "2.0", "500.0", "0.900", "0.880", "0.792"]


def test_null_estimates_read_unknown():
    row = _row(_summary(eta_v=None, eta_o=None, payload_kg=None))
    assert row[3] == "unknown" and row[4] == "unknown" and row[5] == "0.880" and row[6] == "unknown"
    assert "1.000" not in row
