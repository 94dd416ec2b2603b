"""Property-based config parsing: any mutation of a valid config either loads or is refused with
a ConfigError whose every message names a field -- never another exception."""

from __future__ import annotations

import copy
import tomllib

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kilnd.config import DEFAULT_CONFIG, ConfigError, parse_config

BASE = tomllib.loads(DEFAULT_CONFIG.read_text())
# The safety tables, written out, so that mutations reach them too.
BASE["signals"] = {"frozen_s": 30.0, "thermocouple": {"low": -50.0, "high": 2400.0}}
BASE["alarms"] = {"bzt_high": {"limit": 1500.0, "deadband": 10.0, "delay_s": 5.0}, "sensor": {"delay_s": 2.0}}
BASE["drive"]["safe_state"] = {"creep_rpm": 0.3, "hot_above_c": 150.0, "stale_s": 0.2, "max_overrun_s": 1.0}

scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.lists(st.integers(-5, 5), max_size=3)
    | st.dictionaries(st.text(max_size=4), st.integers(), max_size=2)
)


def _paths(obj, prefix=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


PATHS = list(_paths(BASE))
mutation = st.tuples(st.sampled_from(PATHS), st.sampled_from(["set", "delete", "rename"]), scalars)


def _apply(data, path, op, value):
    parent = data
    for p in path[:-1]:
        parent = parent[p]
    last = path[-1]
    if not isinstance(parent, (dict, list)):
        return  # an earlier mutation of the same draw replaced this table: nothing left to mutate
    if op == "set" or isinstance(parent, list):
        parent[last] = value
    elif op == "delete":
        del parent[last]
    else:
        parent[f"{last}_typo"] = parent.pop(last)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(mutation, min_size=1, max_size=3))
def test_a_mutated_config_loads_or_is_refused_with_named_errors(mutations):
    data = copy.deepcopy(BASE)
    for path, op, value in mutations:
        try:
            _apply(data, path, op, value)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier mutation removed or replaced the parent
    try:
        cfg = parse_config(data, "mutated.toml")
    except ConfigError as exc:
        assert exc.errors and all(isinstance(e, str) and e.strip() for e in exc.errors)
        # Each names where: "field.path: message" (or the file, for a file-level problem).
        assert all(": " in e or e.startswith("(") for e in exc.errors), exc.errors  # or a note
        assert str(exc)
    else:
        assert cfg.slice_rc().n == len(cfg.thermal.slices) >= 1
