"""`flightrl inspect`: the table, --json, override flags and profiles, exit status on bad input."""

from __future__ import annotations

import json

import pytest

from flightrl.cli import main
from tests.bagfactory import write_mcap, write_ros1_bag
from tests.conftest import shared_file


def inspect_json(capsys, *argv) -> dict:
    assert main(["inspect", *map(str, argv), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_lists_every_topic_with_its_role(tmp_path, capsys):
    written = write_ros1_bag(tmp_path / "f.bag", attitude_distractor=True)
    report = inspect_json(capsys, written.path)
    assert report["format"] == "rosbag1"
    assert report["selection"] == written.topics
    by_name = {t["name"]: t for t in report["topics"]}
    assert set(by_name) == {*filter(None, written.topics.values()), "/drone/attitude_rpy"}
    assert by_name["/camera/image_raw"]["count"] == len(written.flight.frames)
    assert by_name["/gimbal/angles"]["count"] == len(written.flight.gimbal_times)
    assert by_name["/gimbal/angles"]["type"] == "geometry_msgs/msg/Vector3Stamped"
    assert by_name["/drone/attitude_rpy"]["role"] is None and by_name["/drone/attitude_rpy"]["why"]
    # 20 Hz gimbal, 10 Hz camera: the rate column tells them apart.
    assert by_name["/gimbal/angles"]["rate_hz"] > 1.5 * by_name["/camera/image_raw"]["rate_hz"]


def test_flags_and_profile_change_the_pick(tmp_path, capsys):
    written = write_mcap(tmp_path / "f.mcap", attitude_distractor=True)
    assert inspect_json(capsys, written.path, "--gimbal-topic", "/drone/attitude_rpy")["selection"]["gimbal"] \
        == "/drone/attitude_rpy"
    profile = tmp_path / "p.yaml"
    profile.write_text("gimbal_topic: /drone/attitude_rpy\n")
    assert inspect_json(capsys, written.path, "--profile", profile)["selection"]["gimbal"] == "/drone/attitude_rpy"
    flag_wins = inspect_json(capsys, written.path, "--profile", profile, "--gimbal-topic", "/gimbal/angles")
    assert flag_wins["selection"]["gimbal"] == "/gimbal/angles"


@pytest.mark.slow
def test_missing_topic_exits_2_with_one_line(tmp_path, capsys):
    written = write_ros1_bag(tmp_path / "f.bag")
    assert main(["inspect", str(written.path), "--image-topic", "/nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: ")
    assert str(written.path) in err and "/nope" in err and "/camera/image_raw" in err


def test_bad_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "x.bag"
    bad.write_bytes(b"\0" * 100)
    assert main(["inspect", str(bad)]) == 2
    assert "not a ROS1 bag" in capsys.readouterr().err


@pytest.mark.shared_data
def test_karma_table_says_which_vector3_is_the_gimbal(capsys):
    assert main(["inspect", str(shared_file("derived/karma_real_derived.bag"))]) == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line for line in out.splitlines() if line.startswith("/")}
    assert "gimbal" in lines["/karma/gimbal_status_raw"].split()[4]
    assert "48" in lines["/karma/gimbal_status_raw"].split()
    assert "attitude" in lines["/karma/attitude_rpy"] and lines["/karma/attitude_rpy"].split()[4] == "-"
    assert "60" in lines["/camera/image_raw/compressed"].split()


@pytest.mark.shared_data
def test_video_without_telemetry_says_fixed_angles(capsys):
    # --telemetry none: karma.mp4's own GPMF track would give angles (tests/test_flightlogs.py).
    assert main(["inspect", str(shared_file("real/gopro_karma/karma.mp4")), "--telemetry", "none"]) == 0
    out = capsys.readouterr().out
    assert "video/h264" in out and "362" in out and "fixed angles" in out


# -- start-up: the command line imports a sub-command's flags only when it runs ---------------------------


def test_help_and_inspect_help_import_nothing_heavy():
    """`flightrl --help` (and `inspect --help`) load no numpy, gymnasium, torch, lerobot or rerun (issue 19)."""
    import subprocess
    import sys

    code = """
import sys
from flightrl.cli import main
for argv in (["--help"], ["inspect", "--help"]):
    try:
        main(argv)
    except SystemExit as done:
        assert done.code == 0
heavy = ("numpy", "gymnasium", "torch", "lerobot", "rerun", "pyarrow")
print("HEAVY", sorted(m for m in heavy if m in sys.modules))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "HEAVY []" in done.stdout
    assert "inspect" in done.stdout and "--gimbal-topic" in done.stdout  # both helps printed in full


def test_every_sub_command_parses_its_own_flags(tmp_path):
    """The flags are added when a sub-command is parsed; the parser is built once per call of main."""
    from flightrl.cli import COMMANDS, build_parser

    parser = build_parser()
    args = parser.parse_args(["inspect", "x.bag", "--gimbal-topic", "/g", "--json"])
    assert args.gimbal_topic == "/g" and args.json and args._module.__name__ == "flightrl.cli.inspect"
    for name in COMMANDS:  # every module's add_arguments runs without error
        with pytest.raises(SystemExit) as done:
            build_parser().parse_args([name, "--help"])
        assert done.value.code == 0
