"""Hypothesis strategies for what can arrive on a key: random bytes, and near-valid messages.

A near-valid payload starts from a valid encoded message and breaks it the ways a
buggy, stale or hostile sender would: a field dropped, added or given the wrong type,
NaN, ±inf or 1e308 numbers, huge arrays, negative or far-future ticks, a wrong
version, truncated bytes, an oversized payload. Some mutations leave the message
valid; tests tell the two apart with the real decoder (`is_bad`).
"""

from __future__ import annotations

import string

import msgpack
from hypothesis import strategies as st

from protocol import DECODERS as DATA_DECODERS
from protocol import Cmd, Event, Goal, ProtocolError, Sense
from protocol.control import REPLY_DECODERS, REPLY_MAX_BYTES, FaultPlan, SensingRequest, SlotRequest
from protocol.messages import MAX_BYTES as DATA_MAX_BYTES

# The data plane's messages and the control plane's (protocol/control.py), by message type.
DECODERS = {**DATA_DECODERS, **REPLY_DECODERS}
MAX_BYTES = {**DATA_MAX_BYTES, **REPLY_MAX_BYTES}

finite = st.floats(-1e6, 1e6, allow_nan=False)
vec = lambda n: st.lists(finite, min_size=n, max_size=n).map(tuple)  # noqa: E731
ticks = st.integers(0, 10_000)

# Values of the wrong kind, or at the edges, for any field.
NASTY_FLOATS = [float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 1e300, 1e13, -1e13, 5e-324, -0.0]
NASTY_INTS = [-1, -(2**63), 2**63 - 1, 2**63, 2**64 - 1, 10**6, 0]
weird_value = st.one_of(
    st.none(), st.booleans(), st.sampled_from(NASTY_INTS), st.sampled_from(NASTY_FLOATS),
    st.floats(), st.integers(-(2**63), 2**64 - 1), st.text(max_size=8), st.binary(max_size=16),
    st.lists(st.sampled_from(NASTY_FLOATS), max_size=6),
    st.lists(finite, min_size=1, max_size=6),
    st.sampled_from([10_000]).map(lambda n: [0.0] * n),  # a huge array
    st.dictionaries(st.text(max_size=3), st.integers(-(2**63), 2**64 - 1), max_size=3),
    st.sampled_from([5000]).map(lambda n: "x" * n),
)


def sense_messages() -> st.SearchStrategy[Sense]:
    return st.builds(Sense, ticks, ticks.map(lambda t: t * 10_000_000), vec(4), st.none() | vec(4),
                     st.none() | vec(4), st.none() | vec(2), heading=st.none() | st.floats(-4.0, 4.0),
                     vel=st.none() | vec(2))


def cmd_messages(inc: st.SearchStrategy[str] | None = None) -> st.SearchStrategy[Cmd]:
    return st.builds(Cmd, ticks, ticks, vec(2), st.just("") if inc is None else inc)


def goal_messages() -> st.SearchStrategy[Goal]:
    pos = st.floats(0.01, 1000.0)
    models = st.one_of(
        st.just({}),
        st.fixed_dictionaries({"model": st.just("unicycle"), "offset_m": pos, "model_max_speed_mps": pos,
                               "max_turn_rate_rad_s": pos}),
        st.fixed_dictionaries({"model": st.just("double_integrator"), "max_accel_mps2": pos,
                               "inner_gain_per_s": pos}))
    return models.flatmap(lambda model: st.builds(
        Goal, st.integers(0, 100), ticks, pos, st.floats(0.1, 3.0), st.floats(0.1, 3.0),
        k_r=st.floats(0.1, 3.0), k_theta=st.floats(0.1, 3.0), k_w=st.floats(0.0, 2.0),
        feedforward=st.sampled_from(["known", "dob", "none"]), max_speed_mps=st.floats(0.0, 50.0),
        holder=st.sampled_from(["", "2.0", "2.1"]), **{k: st.just(v) for k, v in model.items()}))


def event_messages() -> st.SearchStrategy[Event]:
    data = st.dictionaries(st.sampled_from(["count", "tick", "robots", "fault", "x"]),
                           st.one_of(st.integers(-5, 2**41), st.lists(st.integers(0, 20), max_size=3),
                                     st.text(max_size=5), st.none()), max_size=3)
    return st.builds(Event, ticks, st.sampled_from(["rejected_message", "fault_start", "fault_end", "run_end", "x"]),
                     st.sampled_from(["world", "robot-1", "recorder"]), st.none() | st.integers(0, 20),
                     st.text(max_size=20), data)


nonces = st.one_of(st.text(string.ascii_letters + string.digits, min_size=8, max_size=64),
                   st.sampled_from(["n0000001", "another1", "someone9"]))


def slot_requests() -> st.SearchStrategy[SlotRequest]:
    return st.builds(SlotRequest, nonces)


def sensing_requests(n: int) -> st.SearchStrategy[SensingRequest]:
    ids = st.lists(st.integers(0, n + 2), max_size=n + 2).map(tuple)
    return st.builds(SensingRequest, st.sampled_from(["a", "host-b", "c_1"]), nonces, ids, ids)


def fault_plans(tables: st.SearchStrategy[dict]) -> st.SearchStrategy[FaultPlan]:
    return st.lists(tables, max_size=3).map(lambda faults: FaultPlan(tuple(faults)))


def _mutate(obj: dict, data: st.DataObject, kind: str) -> bytes:
    """One or more of the mutations, on a decoded valid message."""
    fields = sorted(obj)
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        how = data.draw(st.sampled_from(["drop", "add", "retype", "version", "tick", "nested", "none"]), label="how")
        if how == "drop" and obj:
            obj.pop(data.draw(st.sampled_from(sorted(obj))), None)
        elif how == "add":
            obj[data.draw(st.sampled_from(["extra", "u", "tick", "next", "V", "v ", ""]))] = data.draw(weird_value)
        elif how == "retype" and fields:
            obj[data.draw(st.sampled_from(fields))] = data.draw(weird_value)
        elif how == "version":
            obj["v"] = data.draw(st.sampled_from([0, 2, -1, "1", 1.0, True, None, 2**64 - 1]))
        elif how == "tick":
            name = data.draw(st.sampled_from([f for f in ("tick", "t_ns", "seq") if f in obj] or ["tick"]))
            obj[name] = data.draw(st.sampled_from([-1, -(2**40), 2**62, 2**63 - 1, 2**63, 2**64 - 1, 1.5, "3", 1e19]))
        elif how == "nested" and fields:
            name = data.draw(st.sampled_from(fields))
            value = obj.get(name)
            if isinstance(value, list) and value:
                value = list(value)
                value[data.draw(st.integers(0, len(value) - 1))] = data.draw(weird_value)
                obj[name] = value
    raw = msgpack.packb(obj, use_bin_type=True)
    tail = data.draw(st.sampled_from(["keep", "truncate", "append", "oversize"]), label="bytes")
    if tail == "truncate" and raw:
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif tail == "append":
        raw = raw + data.draw(st.binary(min_size=1, max_size=8))
    elif tail == "oversize":
        obj["pad"] = "x" * (MAX_BYTES[kind] + 1)
        raw = msgpack.packb(obj, use_bin_type=True)
    return raw


def payloads(kind: str, valid: st.SearchStrategy) -> st.SearchStrategy[bytes]:
    """Random bytes, random msgpack, or a valid `kind` message mutated (see the module doc)."""

    @st.composite
    def near_valid(draw: st.DrawFn) -> bytes:
        msg = draw(valid)
        obj = msgpack.unpackb(msg.encode(), raw=False)
        return _mutate(obj, draw(st.data()), kind)

    random_map = st.dictionaries(st.sampled_from(["v", "tick", "t_ns", "u", "target", "seq", "kind", "data"]),
                                 weird_value, max_size=6).map(lambda o: msgpack.packb(o, use_bin_type=True))
    return st.one_of(
        st.binary(max_size=64),
        st.binary(min_size=MAX_BYTES.get(kind, 1024), max_size=MAX_BYTES.get(kind, 1024) + 64)
        if MAX_BYTES.get(kind, 0) <= 4096 else st.binary(max_size=8),
        random_map,
        near_valid(), near_valid(), near_valid(),  # weighted: most cases start from a valid message
    )


def is_bad(kind: str, payload: bytes) -> bool:
    """What the protocol refuses (messages.py): the oracle for "never applies a bad message"."""
    try:
        DECODERS[kind](payload)
    except ProtocolError:
        return True
    return False


# Zenoh key chunks: any UTF-8 but no '*', '$', '?', '#' and no empty chunk; these are near-miss ids.
ID_CHUNKS = st.one_of(
    st.integers(0, 12).map(str),
    st.sampled_from(["-1", "03", "00", "9" * 30, "9" * 5000, "²", "٣", "1.0", "x", " 1", "1 ", "+1", "0x1",
                     "१", "1e3"]),
    st.text(string.ascii_letters + string.digits + "_-.~²٣", min_size=1, max_size=6),
)


def fuzz_settings(max_examples: int):
    """Moderate example counts (the machine is shared) and no per-example deadline."""
    from hypothesis import HealthCheck, settings

    return settings(max_examples=max_examples, deadline=None, derandomize=False,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])
