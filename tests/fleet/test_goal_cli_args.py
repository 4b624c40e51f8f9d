"""`boxpush goal`: what its arguments make, and bad input as one clear line and a non-zero exit
(no router needed: nothing is sent)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from fleet import cli, goal_cli
from protocol import messages as m

REPO = Path(__file__).resolve().parents[2]


def parse(*argv):
    return cli.build_parser(["goal", *argv]).parse_args(["goal", *argv])


def test_put_arguments_make_the_goal():
    g = goal_cli.goal_from_args(parse("put", "g1", "--near", "3", "2.5", "--pose", "5", "-1",
                                      "--heading-deg", "-90", "--tolerance-deg", "180",
                                      "--near-radius-m", "0.8"), seq=4)
    assert isinstance(g, m.Goal)
    assert (g.goal_id, g.box_id, g.near, g.near_radius_m) == ("g1", "", (3.0, 2.5), 0.8)
    assert (g.pose.x, g.pose.y, g.pose.theta) == (5.0, -1.0, pytest.approx(-math.pi / 2))
    assert (g.tolerance_m, g.tolerance_deg, g.seq, g.source) == (0.05, 180.0, 4, "goal-cli")
    assert goal_cli.describe(g).startswith("goal g1: the box near (3, 2.5) within 0.8 m to (5, -1)")


def test_cancel_arguments_make_a_cancelling_goal():
    g = goal_cli.goal_from_args(parse("cancel", "g1"), seq=1)
    assert (g.goal_id, g.cancel) == ("g1", True)


def test_seq_grows_from_one_command_to_the_next():
    args = parse("put", "g1", "--box", "t1", "--pose", "1", "1")
    assert goal_cli.goal_from_args(args).seq < goal_cli.goal_from_args(args).seq


@pytest.mark.parametrize("argv, why", [
    (("put", "g/1", "--box", "t1", "--pose", "1", "1"), "argument ID: invalid goal id 'g/1'"),
    (("put", "g1", "--box", "t1"), "the following arguments are required: --pose"),
    (("put", "g1", "--pose", "1", "1"), "one of the arguments --box --near is required"),
    (("put", "g1", "--box", "t1", "--near", "1", "1", "--pose", "1", "1"),
     "argument --near: not allowed with argument --box"),
    (("put", "g1", "--box", "t 1", "--pose", "1", "1"), "invalid box id 't 1'"),
    (("put", "g1", "--near", "1", "--pose", "1", "1"), "argument --near: expected 2 arguments"),
    (("put", "g1", "--box", "t1", "--pose", "1", "nan"), "--pose: expected a finite number"),
    (("put", "g1", "--box", "t1", "--pose", "1", "x"), "--pose: expected a number, got 'x'"),
    (("put", "g1", "--box", "t1", "--pose", "1", "1", "--timeout", "-1"), "seconds >= 0"),
    (("cancel",), "the following arguments are required: ID"),
    (("list", "--colour"), "unrecognized arguments: --colour"),
    (("push",), "invalid choice: 'push'"),
])
def test_bad_arguments_are_usage_errors(argv, why, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["goal", *argv])
    assert e.value.code == 2
    assert why in capsys.readouterr().err


@pytest.mark.parametrize("extra, why", [
    (("--tolerance-m", "0"), "--tolerance-m: must be > 0.0, got 0.0"),
    (("--tolerance-m", "20"), "--tolerance-m: must be <= 10.0"),
    (("--tolerance-deg", "-5"), "--tolerance-deg: must be > 0.0"),
    (("--near-radius-m", "0"), "--near-radius-m: must be > 0.0"),
])
def test_values_the_goal_refuses_name_their_option(extra, why, capsys):
    assert cli.main(["goal", "put", "g1", "--box", "t1", "--pose", "1", "1", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("boxpush goal: ") and why in err


def test_a_bad_goal_is_one_line_from_the_command_too():
    res = subprocess.run([sys.executable, "-m", "fleet.cli", "goal", "put", "g1", "--box", "t1",
                          "--near", "1", "2", "--pose", "1", "1"], capture_output=True, text=True,
                         cwd=REPO, timeout=60)
    assert res.returncode == 2 and "not allowed with argument --box" in res.stderr
    assert "Traceback" not in res.stderr
