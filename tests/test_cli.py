"""The command line."""

import json

import pytest

from pidjax._cli import main


def test_evaluate_json(capsys):
    assert main(["evaluate", "--delay", "0.1", "--gains", "8.2,21.5,0.33", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["stable"] is True
    for key in ("mse", "iae", "ise", "itae", "itse", "overshoot_percent", "settling_time", "gain_margin", "ms"):
        assert isinstance(row[key], float)


def test_evaluate_paper_mode_table(capsys):
    assert (
        main(
            ["evaluate", "--delay", "0.1", "--gains", "8.2,21.5,0.33", "--delay-model", "dfr2", "--convention", "paper"]
        )
        == 0
    )
    assert "ITAE" in capsys.readouterr().out


def test_demo_reproduces_table2(capsys):
    assert main(["demo", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert len(rows) == 9
    assert all(abs(r["itae_difference_percent"]) < 2 for r in rows)


@pytest.mark.parametrize(
    "argv", [["evaluate", "--delay", "-1", "--gains", "1,1,1"], ["evaluate", "--delay", "0.1", "--gains", "1,1"]]
)
def test_bad_input_exits_with_message(argv, capsys):
    assert main(argv) == 2
    assert "pidjax: error:" in capsys.readouterr().err
