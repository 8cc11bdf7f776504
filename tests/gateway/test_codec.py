"""The bus contract: DBC loads strict, codec agrees with cantools, E2E agrees with autosar-e2e."""

import math

import cantools
import pytest
from e2e.p01 import E2E_P01_DATAID_BOTH, e2e_p01_check, e2e_p01_protect
from hypothesis import given
from hypothesis import strategies as st
from vdyn.gateway.codec import (
    DEFAULT_DBC,
    Codec,
    EncodeError,
    bus_load,
    frame_bits_worst_case,
    load_layouts,
)

from vdyn.errors import DbcError

CODEC = Codec()
DB = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
NAMES = [m.name for m in CODEC.layouts]
FIXED = (["WHEEL_FL", "WHEEL_FR", "WHEEL_RL", "WHEEL_RR", "BODY_IMU", "VEHICLE_SPEED",
          "OBSTACLE", "VDYN_FL", "VDYN_FR", "VDYN_RL", "VDYN_RR", "VDYN_STATUS"])


def test_dbc_has_the_fixed_names_and_e2e_header():
    assert sorted(NAMES) == sorted(FIXED)
    for msg in DB.messages:
        crc, ctr = msg.get_signal_by_name("CRC"), msg.get_signal_by_name("Counter")
        assert (crc.start, crc.length) == (0, 8)
        assert (ctr.start, ctr.length) == (8, 4)
        assert msg.cycle_time in (4, 20)
        assert msg.senders and msg.comment
        for sig in msg.signals:
            assert sig.minimum is not None and sig.maximum is not None
    speed = DB.get_message_by_name("VEHICLE_SPEED")
    assert speed.cycle_time == 20
    for c in ("FL", "FR", "RL", "RR"):
        assert {s.name for s in DB.get_message_by_name(f"VDYN_{c}").signals} >= {
            "BodyVel", "WheelVel", "TireForce", "Status"}


def test_scaling_covers_the_physical_range_with_resolution():
    wheel = CODEC.layout("WHEEL_FL")
    acc, defl = wheel.signal("Accel"), wheel.signal("DamperDefl")
    assert acc.raw_min * acc.scale <= -100 and acc.raw_max * acc.scale >= 100
    assert defl.raw_max * defl.scale >= 0.15 and defl.scale <= 5e-5
    imu = CODEC.layout("BODY_IMU")
    assert imu.signal("AccelZ").scale <= 0.01
    assert imu.signal("RollRate").raw_max * imu.signal("RollRate").scale >= 3.0
    assert CODEC.layout("VEHICLE_SPEED").signal("Speed").raw_max * 0.002 >= 80
    force = CODEC.layout("VDYN_FL").signal("TireForce")
    assert force.raw_max * force.scale >= 15000


def test_bus_load_worst_case_within_35_percent():
    # hand count: 8 data bytes, 11-bit id -> 135 bits (Davis et al. 2007)
    assert frame_bits_worst_case(8) == 135
    assert frame_bits_worst_case(0) == 55
    assert frame_bits_worst_case(8, extended=True) == 160
    load = bus_load()
    expected = sum(frame_bits_worst_case(m.length) / (m.cycle_time / 1000) for m in DB.messages)
    assert load == pytest.approx(expected / 1e6)
    assert load <= 0.35


def _values(layout, draw_raw):
    return {s.name: draw_raw(s) * s.scale + s.offset for s in layout.signals}


@st.composite
def frames(draw):
    name = draw(st.sampled_from(NAMES))
    layout = CODEC.layout(name)
    values = {s.name: draw(st.integers(s.raw_min, s.raw_max)) * s.scale + s.offset
              for s in layout.signals}
    return name, values, draw(st.integers(0, 100)), draw(st.floats(0, 1e6))


@given(frames())
def test_round_trip_against_cantools(case):
    name, values, counter, t = case
    msg = CODEC.encode(name, values, counter, t)
    assert msg.timestamp == t and msg.dlc == len(msg.data)
    ours = CODEC.decode(msg)
    theirs = DB.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
    assert ours["Counter"] == counter % 15 == theirs["Counter"]
    for key, value in values.items():
        assert ours[key] == pytest.approx(value, abs=1e-9)
        assert theirs[key] == pytest.approx(ours[key], abs=1e-9)
    # cantools encodes the same bits (strict off: raw range may exceed the DBC range)
    raw = dict(theirs)
    raw["CRC"] = 0
    again = bytearray(DB.encode_message(msg.arbitration_id, raw, strict=False))
    e2e_p01_protect(again, msg.arbitration_id, data_id_mode=E2E_P01_DATAID_BOTH,
                    increment_counter=False)
    assert bytes(again) == bytes(msg.data)


@given(frames())
def test_e2e_matches_autosar_e2e(case):
    name, values, counter, t = case
    msg = CODEC.encode(name, values, counter, t)
    data = bytearray(msg.data)
    assert e2e_p01_check(data, msg.arbitration_id, data_id_mode=E2E_P01_DATAID_BOTH)
    assert Codec.crc_ok(msg.arbitration_id, data)
    oracle = bytearray(data)
    oracle[0] = 0
    e2e_p01_protect(oracle, msg.arbitration_id, data_id_mode=E2E_P01_DATAID_BOTH,
                    increment_counter=False)
    assert oracle == data
    flipped = bytearray(data)
    flipped[-1] ^= 0x01  # a single-bit error is always caught by CRC-8
    assert not Codec.crc_ok(msg.arbitration_id, flipped)


def test_data_id_is_the_identifier():
    data = bytearray(CODEC.encode("WHEEL_FL", {"Accel": 1.0, "DamperDefl": 0.0}, 5, 0.0).data)
    assert Codec.crc_ok(0x101, data)
    assert sum(Codec.crc_ok(i, data) for i in range(0x102, 0x200)) < 10  # masquerade caught


def test_counter_wraps_0_to_14_like_profile_1():
    seq = [CODEC.decode(CODEC.encode("VEHICLE_SPEED", {"Speed": 10.0}, k, 0.0))["Counter"]
           for k in range(32)]
    assert seq == [k % 15 for k in range(32)]
    # the library's own increment agrees: 14 -> 0
    data = bytearray(CODEC.encode("VEHICLE_SPEED", {"Speed": 10.0}, 14, 0.0).data)
    e2e_p01_protect(data, 0x110, data_id_mode=E2E_P01_DATAID_BOTH, increment_counter=True)
    assert data[1] & 0x0F == 0


def test_encode_saturates_and_refuses_bad_input():
    msg = CODEC.encode("WHEEL_FL", {"Accel": 1e6, "DamperDefl": -1e6}, 0, 0.0)
    out = CODEC.decode(msg)
    assert out["Accel"] == pytest.approx(16383 * 0.0125)
    assert out["DamperDefl"] == pytest.approx(-8192 * 2e-5)
    with pytest.raises(EncodeError, match='"WHEEL_FL.Accel" is not finite'):
        CODEC.encode("WHEEL_FL", {"Accel": math.nan, "DamperDefl": 0.0}, 0, 0.0)
    with pytest.raises(EncodeError, match='"WHEEL_FL.DamperDefl" is missing'):
        CODEC.encode("WHEEL_FL", {"Accel": 0.0}, 0, 0.0)
    with pytest.raises(EncodeError, match='no signal "Acel"'):
        CODEC.encode("WHEEL_FL", {"Acel": 0.0, "Accel": 0.0, "DamperDefl": 0.0}, 0, 0.0)
    with pytest.raises(DbcError, match='no message "WHEEL_XX"'):
        CODEC.encode("WHEEL_XX", {}, 0, 0.0)


def test_bad_dbc_names_the_file(tmp_path):
    bad = tmp_path / "bad.dbc"
    bad.write_text(DEFAULT_DBC.read_text().replace(" SG_ Counter : 8|4@1+", " SG_ Cnt : 8|4@1+"))
    with pytest.raises(DbcError, match=r'bad\.dbc: message "BODY_IMU" has no signal "Counter"'):
        load_layouts(bad)
    with pytest.raises(DbcError, match="missing.dbc: cannot read"):
        load_layouts(tmp_path / "missing.dbc")


@pytest.mark.parametrize("fixture, match", [
    ("no_cycle_time.dbc", 'message "VEHICLE_SPEED" has no GenMsgCycleTime'),
    ("big_endian_speed.dbc", 'signal "VEHICLE_SPEED.Speed" must be little endian'),
    ("counter_high_nibble.dbc", r'signal "VEHICLE_SPEED.Counter" must be bits 8\.\.11'),
    ("not_strict.dbc", "not a valid DBC"),
])
def test_dbc_fixtures_that_break_the_contract(fixture, match):
    path = DEFAULT_DBC.parent.parent / "tests" / "data" / "dbc" / fixture
    with pytest.raises(DbcError, match=f"{fixture}: {match}"):
        load_layouts(path)


@given(frames())
def test_fused_frame_packer_equals_encode(case):
    name, values, counter, t = case
    layout = CODEC.layout(name)
    clipped = [min(max(values[s.name], s.minimum), s.maximum) for s in layout.signals]
    fused = CODEC.frame_packer(layout.frame_id)(*clipped, counter)
    assert bytes(fused) == bytes(CODEC.encode(name, dict(zip([s.name for s in layout.signals],
                                                             clipped, strict=True)),
                                              counter, t).data)
    assert Codec.crc_ok(layout.frame_id, fused)
