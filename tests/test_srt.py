"""DJI .SRT telemetry: the real sample file and the newer bracketed format."""

from __future__ import annotations

import re

import pytest

from flightrl.errors import SourceError
from flightrl.ingest.sources.srt import parse_srt, parse_srt_entries
from tests.conftest import shared_file

SAMPLE = "real/dji_srt/mix_p4rtk_mavic2pro.srt"


def test_real_sample_gimbal_angles_match_the_file_text():
    path = shared_file(SAMPLE)
    records = parse_srt(path)
    # The file's own G.PRY (pitch, roll, yaw) triples, read with a plain regex independent of the parser.
    text = path.read_text(encoding="utf-8-sig")
    triples = [tuple(map(float, m)) for m in re.findall(r"G\.PRY \(([-\d.]+)°, ([-\d.]+)°, ([-\d.]+)°\)", text)]
    assert len(records) == len(triples) == 6
    for record, (pitch, roll, yaw) in zip(records, triples, strict=True):
        assert (record.pitch_deg, record.roll_deg, record.yaw_deg) == (pitch, roll, yaw)
    assert [r.pitch_deg for r in records] == [-27.3, -29.8, -43.8, -45.4, -45.4, -45.4]
    assert min(r.pitch_deg for r in records) == -45.4 and max(r.pitch_deg for r in records) == -27.3


def test_real_sample_times_and_other_fields():
    entries = parse_srt_entries(shared_file(SAMPLE))
    assert len(entries) == 12
    first = entries[0]
    assert first.t_start == pytest.approx(15 * 60 + 4.904) and first.t_end == pytest.approx(15 * 60 + 5.905)
    assert (first.aircraft_pitch_deg, first.aircraft_roll_deg, first.aircraft_yaw_deg) == (-8.9, 2.9, -75.0)
    assert (first.longitude, first.latitude, first.height_m) == (-59.409424, -34.6502, 17.39)
    # The Mavic 2 Pro half of the file has position but no gimbal angles.
    assert entries[6].gimbal_pitch_deg is None and entries[6].altitude_m == pytest.approx(120.060997)
    assert [e.index for e in entries] == list(range(1, 13))
    assert all(a.t_start < b.t_start for a, b in zip(entries, entries[1:], strict=False))


def test_bracketed_gimbal_fields(tmp_path):
    srt = tmp_path / "DJI_0001.SRT"
    srt.write_text(
        "1\n00:00:00,000 --> 00:00:00,033\n<font size=\"28\">FrameCnt: 1, DiffTime: 33ms\n"
        "[latitude: 22.5] [longitude: 113.9] [rel_alt: 30.1 abs_alt: 80.0] "
        "[gb_yaw: 12.4 gb_pitch: -60.2 gb_roll: 0.1] </font>\n\n"
        "2\n00:00:00,033 --> 00:00:00,066\n[gb_yaw: 12.9 gb_pitch: -61.0 gb_roll: 0.0]\n")
    records = parse_srt(srt)
    assert [(r.t, r.yaw_deg, r.pitch_deg, r.roll_deg) for r in records] == [
        (0.0, 12.4, -60.2, 0.1), (0.033, 12.9, -61.0, 0.0)]
    assert parse_srt_entries(srt)[0].height_m == 30.1


def test_file_without_entries_is_a_source_error(tmp_path):
    bad = tmp_path / "notes.srt"
    bad.write_text("just some text\n")
    with pytest.raises(SourceError) as err:
        parse_srt(bad)
    assert err.value.where == str(bad) and err.value.fix
    with pytest.raises(SourceError, match="not found"):
        parse_srt(tmp_path / "missing.srt")
