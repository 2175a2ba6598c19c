"""Scenario files, fuzzed: hypothesis-generated TOML (the shipped scenarios with mutated values,
types and keys, and random text) either loads or is refused in one line; never another exception."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from protocol.errors import BadInput
from tests.conftest import ROOT, SCENARIOS
from tests.fuzz import CASES
from tests.fuzz.payloads import fuzz_settings
from world.scenario.file import load_scenario
from world.scenario.placement import initial_positions
from world.scenario.toml_reader import tomllib

BASES = [tomllib.loads(p.read_text()) for p in sorted(SCENARIOS.glob("*.toml"))]
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(doc: dict) -> str:
    """A small TOML writer: scalars first, then tables, then arrays of tables."""
    lines = [f"{_key(k)} = {_value(v)}" for k, v in doc.items()
             if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"\n[{_key(k)}]")
            lines += [f"{_key(kk)} = {_value(vv)}" for kk, vv in v.items()]
    for k, v in doc.items():
        if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for table in v:
                lines.append(f"\n[[{_key(k)}]]")
                lines += [f"{_key(kk)} = {_value(vv)}" for kk, vv in table.items()]
    return "\n".join(lines) + "\n"


toml_scalar = st.one_of(
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 0.0, -0.0, -1.0, 1e-300, 5e-324,
                     0, -1, 1, 2**63 - 1, -(2**63), 10**6, 10**9, True, False, "", "x", "uniform", "random",
                     "realtime", "all", "0-99999999999", "\u00e9\u2603"]),
    st.floats(-1e4, 1e4), st.integers(-(2**63), 2**63 - 1), st.text(max_size=10),
)
toml_value = st.one_of(
    toml_scalar, st.lists(toml_scalar, max_size=12),
    st.lists(st.lists(st.floats(-200, 200), min_size=2, max_size=3), max_size=12),  # points
    st.sampled_from([10_000, 20_000]).map(lambda n: [1.0] * n),  # huge arrays
    st.dictionaries(st.sampled_from(["kind", "xy", "x", "half_width_m", "radius_m"]), toml_scalar, max_size=3),
)


@st.composite
def scenario_docs(draw) -> dict:
    doc = json.loads(json.dumps(draw(st.sampled_from(BASES))))  # a deep copy
    for _ in range(draw(st.integers(1, 4))):
        tables = [doc] + [v for v in doc.values() if isinstance(v, dict)] + [
            t for v in doc.values() if isinstance(v, list) for t in v if isinstance(t, dict)]
        table = draw(st.sampled_from(tables))
        how = draw(st.sampled_from(["retype", "retype", "drop", "add", "nested"]))
        keys = sorted(table)
        if how == "retype" and keys:
            table[draw(st.sampled_from(keys))] = draw(toml_value)
        elif how == "drop" and keys:
            table.pop(draw(st.sampled_from(keys)))
        elif how == "add":
            name = draw(st.sampled_from(["extra", "count", "kind", "faults", "robots", "seed", "mode", "k_r"]))
            table[name] = draw(toml_value)
        elif how == "nested":
            nested = [k for k in keys if isinstance(table[k], dict)]
            if nested:
                inner = table[draw(st.sampled_from(nested))]
                inner[draw(st.sampled_from(sorted(inner) + ["extra"]))] = draw(toml_value)
    if draw(st.booleans()):
        doc.setdefault("faults", [])
        if isinstance(doc["faults"], list):
            doc["faults"].append(draw(st.dictionaries(
                st.sampled_from(["kind", "start_s", "end_s", "robots", "delay_ms", "jitter_ms", "probability",
                                 "link", "std_m", "bias_m", "side", "burst_ticks"]), toml_scalar, max_size=5)))
    return doc


documents = st.one_of(
    scenario_docs().map(to_toml), scenario_docs().map(to_toml), scenario_docs().map(to_toml),
    st.text(max_size=200),  # random text
    st.text("[]=\"'{}.,\n #abc123", max_size=120),  # TOML-ish punctuation soup
    st.binary(max_size=100).map(lambda b: b.decode("latin-1")),
)


def _check(path: Path) -> None:
    try:
        scenario = load_scenario(path)
    except BadInput as err:  # ScenarioError is a BadInput: exit code 2 in every verb
        text = str(err)
        assert text and "\n" not in text and "Traceback" not in text, text
        assert text.startswith(str(path)), text
        return
    try:  # what `zenform run` does next, before any process starts
        initial_positions(scenario, scenario.rng("initial"))
    except BadInput as err:
        assert "\n" not in str(err)


@fuzz_settings(200)
@given(documents)
def test_scenario_files_load_or_fail_in_one_line(text):
    CASES["scenario file (load_scenario)"] += 1
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        _check(path)


@fuzz_settings(40)
@given(st.binary(max_size=200))
def test_scenario_files_that_are_not_text(data):
    CASES["scenario file (bytes)"] += 1
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_bytes(data)
        _check(path)


@fuzz_settings(4)
@given(scenario_docs().map(to_toml), st.sampled_from(["world", "run"]))
def test_scenario_files_through_the_real_command(text, verb):
    """A sample through `zenform world FILE` / `zenform run FILE` as a subprocess: with an endpoint that
    does not parse, a valid file still starts nothing, and a bad one is refused in one line."""
    CASES[f"scenario file (zenform {verb} subprocess)"] += 1
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.toml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        extra = ["--connect", "tcp/nowhere"] if verb == "world" else ["--listen", "tcp/nowhere", "--out", tmp]
        res = subprocess.run([sys.executable, "-m", "zenform", verb, str(path), *extra], capture_output=True,
                             text=True, timeout=60, cwd=ROOT, stdin=subprocess.DEVNULL)
        lines = res.stderr.strip().splitlines()
        warnings = [line for line in lines if line.startswith("zenform: warning:")]
        errors = [line for line in lines if line not in warnings]
        assert res.returncode == 2 and len(errors) == 1 and "Traceback" not in res.stderr, res.stderr
        assert str(path) in errors[0] or "tcp/nowhere" in errors[0], errors[0]
        assert not list(Path(tmp).rglob("*.mcap"))


def test_regression_integer_beyond_any_float():
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.toml"
        path.write_text((SCENARIOS / "uniform_circle.toml").read_text().replace("radius_m = 100.0",
                                                                              "radius_m = " + "9" * 400))
        try:
            load_scenario(path)
        except BadInput as err:
            assert "formation.radius_m" in str(err) and "\n" not in str(err)
        else:
            raise AssertionError("loaded")
