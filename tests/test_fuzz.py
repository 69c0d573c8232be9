"""Property-based fuzzing of what users hand the library (issue 13).

- every config key, broken on its own, is refused by its key path; random values at random
  keys are either refused that way or accepted and round-trip through the schema;
- random bytes as a config file, and as each file of a model directory, are refused with one
  :class:`~neural_samm.config.ConfigError` line naming the file (never another exception);
- random small valid configs run end to end through the CLI.

The fast suite runs a fixed (derandomized) sample of each target; the slow suite runs 10^4
random examples per target (``make test-slow``).
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from neural_samm.config import ConfigError, config_to_dict, load_config, parse_config
from neural_samm.config.adversary import params_model
from neural_samm.config.experiment import SECTIONS, ExperimentConfig
from neural_samm.registry import ADVERSARIES

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "models" / "grid_critic_dqn"
READ_FILES = ("card.yaml", "config.yaml", "metrics.json", "q_network.pt", "demos.pt",
              "policy.pt", "adversary_kernel.pt")

FAST = settings(max_examples=60, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
SLOW = settings(max_examples=10_000, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


def _key_paths() -> list[tuple[dict, str]]:
    """``(config with the key set to a placeholder, key path)`` for every key of the schema:
    the top level, every section, every adversary kind's own keys."""
    out = [({name: None}, name) for name in ExperimentConfig.model_fields
           if name not in SECTIONS]
    for sec, model in SECTIONS.items():
        out += [({sec: {f: None}}, f"{sec}.{f}") for f in model.model_fields]
    for kind in ADVERSARIES.names():
        out += [({"adversary": {"kind": kind, f: None}}, f"adversary.{f}")
                for f in params_model(kind).model_fields if f != "kind"]
    return out


KEYS = _key_paths()


def _with(data: dict, value) -> dict:
    """``data`` with its placeholder replaced by ``value``."""
    (top, inner), = data.items()
    if not isinstance(inner, dict):
        return {top: value}
    return {top: {k: (value if v is None else v) for k, v in inner.items()}}


@pytest.mark.parametrize("data, path", KEYS, ids=[p for _, p in KEYS])
def test_every_key_refuses_a_wrong_type_by_its_key_path(data, path):
    with pytest.raises(ConfigError) as err:
        parse_config(_with(data, {"broken": {"x": 1}}))
    assert path in str(err.value)


_scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.integers(-2**70, 2**70),
                     st.floats(allow_nan=True, allow_infinity=True),
                     st.text(max_size=12), st.sampled_from(["", "auto", "0", "1e9", "-1"]))
_values = st.recursive(_scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                         st.dictionaries(st.text(max_size=5),
                                                                         inner, max_size=3)),
                       max_leaves=6)


# a key path: names, [index] and odd keys quoted as Python literals ('', 'a b', 1.5), then ": "
_SEG = r"""(?:[A-Za-z_][A-Za-z0-9_]*|'(?:[^'\\]|\\.)*'|"(?:[^"\\]|\\.)*"|-?[0-9][0-9.e+-]*)"""
_KEY_LINE = re.compile(rf"^{_SEG}(?:\[\d+\]|\.{_SEG})*: ")


def _check_value(index: int, value) -> None:
    data, _ = KEYS[index % len(KEYS)]
    try:
        cfg = parse_config(_with(data, value))
    except ConfigError as err:
        # every line names the key it is about: the broken one, or one it made invalid
        assert all(_KEY_LINE.match(line) for line in err.errors), err.errors
        return
    # accepted: the config round-trips through its own dump
    assert config_to_dict(parse_config(config_to_dict(cfg))) == config_to_dict(cfg)


@FAST
@given(index=st.integers(0, 10_000), value=_values)
def test_random_values_at_random_keys_are_refused_by_path_or_round_trip(index, value):
    _check_value(index, value)


@pytest.mark.slow
@SLOW
@given(index=st.integers(0, 10_000), value=_values)
def test_random_values_at_random_keys_many(index, value):
    _check_value(index, value)


def _check_config_bytes(tmp_path: Path, blob: bytes) -> None:
    path = tmp_path / "fuzz.yaml"
    path.write_bytes(blob)
    try:
        load_config(path)
    except ConfigError as err:
        assert str(err).startswith(str(path)), str(err)


_yamlish = st.one_of(st.binary(max_size=300),
                     st.builds(lambda a, b: a + b, st.sampled_from([b"env:\n  rows: ",
                                                                   b"irl: {iterations: ",
                                                                   b"a: &x [1]\nb: *x\n"]),
                               st.binary(max_size=60)))


@FAST
@given(blob=_yamlish)
def test_random_bytes_as_a_config_file_are_refused_naming_the_file(tmp_path, blob):
    _check_config_bytes(tmp_path, blob)


@pytest.mark.slow
@SLOW
@given(blob=_yamlish)
def test_random_bytes_as_a_config_file_many(tmp_path, blob):
    _check_config_bytes(tmp_path, blob)


@pytest.fixture(scope="module")
def model_copy(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("model") / "grid_critic_dqn"
    shutil.copytree(MODEL, root)
    return root


def _check_model_bytes(root: Path, name: str, blob: bytes) -> None:
    from neural_samm.jobs.evaluate import check_model_dir

    original = (MODEL / name).read_bytes()
    if blob == original:
        return
    (root / name).write_bytes(blob)
    try:
        with pytest.raises(ConfigError) as err:
            check_model_dir(root)
        line = str(err.value)
        assert "\n" not in line and str(root / name) in line, line
    finally:
        (root / name).write_bytes(original)


def test_the_model_copy_is_accepted_before_it_is_broken(model_copy):
    from neural_samm.jobs.evaluate import check_model_dir

    check_model_dir(model_copy)


@FAST
@given(name=st.sampled_from(READ_FILES),
       blob=st.one_of(st.binary(max_size=200), st.sampled_from([b"", b"{}", b"[]", b"null"])))
def test_random_bytes_as_a_model_file_are_refused_naming_the_file(model_copy, name, blob):
    _check_model_bytes(model_copy, name, blob)


@pytest.mark.slow
@SLOW
@given(name=st.sampled_from(READ_FILES), blob=st.binary(max_size=400))
def test_random_bytes_as_a_model_file_many(model_copy, name, blob):
    _check_model_bytes(model_copy, name, blob)


_small_runs = st.fixed_dictionaries({
    "env.rows": st.integers(3, 5), "env.cols": st.integers(3, 5),
    "adversary.kind": st.sampled_from(["none", "uniform", "rs", "critic", "optimal"]),
    "irl.method": st.sampled_from(["samm", "max_margin", "mce", "sa_mce"]),
    "irl.iterations": st.integers(1, 3), "irl.mce_steps": st.integers(1, 20),
    "features.kind": st.sampled_from(["paper_grid", "one_hot", "rbf"]),
    "demos.exact": st.booleans(), "seed": st.integers(0, 2**31),
})


def _run_small(tmp_path: Path, keys: dict) -> None:
    from neural_samm.cli import main

    rows, cols = keys["env.rows"], keys["env.cols"]
    overrides = [f"{k}={v}" for k, v in keys.items() if k not in ("env.rows", "env.cols")]
    overrides += [f"env.rows={rows}", f"env.cols={cols}", f"env.goal=[{rows - 1},{cols - 1}]",
                  "env.danger=[[1,1]]", "env.initial=[[0,0,0.5],[2,0,0.5]]",
                  "irl.inner_steps=20", "features.true_kind=paper_grid"]
    if not keys["demos.exact"]:
        overrides += ["demos.episodes=20", "demos.max_steps=20"]
    out = tmp_path / "run"
    if out.exists():
        shutil.rmtree(out)
    assert main(["irl", "--out", str(out), "--quiet", *overrides]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["method"] == keys["irl.method"]
    assert metrics["adversary"] == keys["adversary.kind"]


@settings(max_examples=6, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(keys=_small_runs)
def test_random_small_valid_configs_run_end_to_end(tmp_path, keys):
    _run_small(tmp_path, keys)


@pytest.mark.slow
@settings(max_examples=100, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(keys=_small_runs)
def test_random_small_valid_configs_run_end_to_end_many(tmp_path, keys):
    _run_small(tmp_path, keys)


@pytest.mark.parametrize("blob", [
    # found by the slow suite: bytes that make torch.load's unpickler decode a string
    b"c\x80\x00",
    b"cF\xeb\xd9\x05\xfa\x00\xb4\x07\xbd\x88 +\x17\x8e\xb6X.\x8c}z\xa9\xb0\x8c\xab\xc53\xbbf",
    b"U\xe2\xbe\xae_\xefd\xb1|\xb1\xaay\xba\x13'\x16XVA\xf3\xa9\x03\x18\x1a\xb1T@t\xf2\x0f",
])
def test_demos_bytes_that_fail_to_decode_are_refused_naming_the_file(model_copy, blob):
    _check_model_bytes(model_copy, "demos.pt", blob)
