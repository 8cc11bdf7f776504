"""Bad input gets a clear answer: random frames, bit flips, wrong DLCs, unknown ids, floods,
counter repeats, out-of-range values with a valid CRC -> no exception, every cycle yields all four
VDYN frames, every output finite and inside the DBC range; same frames -> same output."""

import math

import can
from e2e.p01 import e2e_p01_check
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from vdyn.gateway.codec import Codec
from vdyn.gateway.synthetic import generate

CODEC = Codec()
BASE = generate(0.8, seed=11).frames
INPUT_IDS = [CODEC.layout(n).frame_id for n in ("BODY_IMU", "WHEEL_FL", "WHEEL_FR", "WHEEL_RL",
                                                "WHEEL_RR", "VEHICLE_SPEED", "OBSTACLE")]
OUT = ("VDYN_FL", "VDYN_FR", "VDYN_RL", "VDYN_RR", "VDYN_STATUS")
SETTINGS = settings(max_examples=20, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _msg(t, ident, data, **kw):
    return can.Message(timestamp=t, arbitration_id=ident, is_extended_id=ident > 0x7FF,
                       data=bytearray(data), dlc=len(data), **kw)


@st.composite
def mutations(draw):
    """A list of (position, kind, params) edits of the base stream."""
    n = draw(st.integers(1, 40))
    edits = []
    for _ in range(n):
        pos = draw(st.integers(0, len(BASE) - 1))
        kind = draw(st.sampled_from(["random", "flip", "dlc", "unknown", "flood", "repeat",
                                     "range", "drop", "remote"]))
        edits.append((pos, kind, draw(st.integers(0, 2**32 - 1))))
    return edits


def _apply(edits):
    import random

    frames = list(BASE)
    inserts = {}
    drops = set()
    for pos, kind, seed in edits:
        r = random.Random(seed)
        m = frames[pos]
        t = m.timestamp
        if kind == "random":
            ident = r.choice(INPUT_IDS)
            new = [_msg(t, ident, bytes(r.getrandbits(8) for _ in range(r.randint(0, 8))))]
        elif kind == "flip":
            data = bytearray(m.data)
            data[r.randrange(len(data))] ^= 1 << r.randrange(8)
            new = [_msg(t, m.arbitration_id, data)]
            drops.add(pos)
        elif kind == "dlc":
            data = bytes(m.data) + bytes(r.randint(1, 3)) if r.random() < 0.5 else m.data[:-1]
            new = [_msg(t, m.arbitration_id, data)]
            drops.add(pos)
        elif kind == "unknown":
            new = [_msg(t, r.choice([0x0, 0x7FF, 0x555, 0x1ABCDEF, 0x200]),
                        bytes(r.getrandbits(8) for _ in range(8)))]
        elif kind == "flood":  # 10x rate with fresh counters and plausible values
            name = CODEC.by_id[m.arbitration_id].name
            values = {k: v for k, v in CODEC.decode(m).items() if k not in ("CRC", "Counter")}
            c0 = m.data[1] & 0x0F
            new = [CODEC.encode(name, values, c0 + k, t + k * 4e-4) for k in range(1, 10)]
        elif kind == "repeat":
            new = [_msg(t + 1e-5, m.arbitration_id, m.data)]
        elif kind == "range":  # raw extremes with a valid CRC
            layout = CODEC.by_id[m.arbitration_id]
            values = {s.name: (s.raw_min if r.random() < 0.5 else s.raw_max) * s.scale + s.offset
                      for s in layout.signals}
            new = [CODEC.encode(layout.name, values, (m.data[1] & 0x0F) + 1, t + 1e-5)]
        elif kind == "drop":
            new = []
            drops.add(pos)
        else:
            new = [can.Message(timestamp=t, arbitration_id=m.arbitration_id,
                               is_extended_id=False, is_remote_frame=True, dlc=m.dlc)]
        inserts.setdefault(pos, []).extend(new)
    out = []
    for k, m in enumerate(frames):
        if k not in drops:
            out.append(m)
        out.extend(inserts.get(k, []))
    return out


def _check_outputs(results):
    for r in results:
        names = [CODEC.by_id[m.arbitration_id].name for m in r.frames]
        assert names == list(OUT)
        assert all(m.timestamp == r.t for m in r.frames)
        for m in r.frames:
            layout = CODEC.by_id[m.arbitration_id]
            assert e2e_p01_check(bytearray(m.data), m.arbitration_id)
            for s in layout.signals:
                v = CODEC.decode(m)[s.name]
                assert math.isfinite(v) and s.minimum <= v <= s.maximum, (layout.name, s.name)
        assert all(math.isfinite(v) for v in (*r.body_vel, *r.wheel_vel, *r.tire_force))


@SETTINGS
@given(mutations(), st.sampled_from(["srukf", "srukf_xo", "ekf"]))
def test_bad_input_never_escapes(bus, edits, kind):
    frames = _apply(edits)
    results, proc = bus.run_all(frames, {"estimator": {"kind": kind}})
    _check_outputs(results)
    assert len(results) >= 0.8 / 0.004 - 2
    st_ = proc.stats
    assert st_["frames_in"] == len(frames) and st_["frames_out"] == 5 * len(results)


@SETTINGS
@given(st.lists(st.tuples(st.floats(0, 0.5), st.sampled_from(INPUT_IDS + [0x300]),
                          st.binary(min_size=0, max_size=8)), min_size=1, max_size=300))
def test_pure_noise_frames(bus, raw):
    """Frames that are pure noise (any time order) still give well-formed cycles."""
    frames = [_msg(t, i, d) for t, i, d in raw]
    results, _ = bus.run_all(frames)
    _check_outputs(results)


@settings(max_examples=5, deadline=None)
@given(mutations())
def test_same_frames_same_output(bus, edits):
    frames = _apply(edits)
    a, _ = bus.run_all(frames)
    b, _ = bus.run_all(frames, chunk=13)
    assert [(m.timestamp, bytes(m.data)) for r in a for m in r.frames] == [
        (m.timestamp, bytes(m.data)) for r in b for m in r.frames]
