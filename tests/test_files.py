"""Run-folder files: atomic writes honour the umask and leave nothing behind; any policy file is
loaded or refused in one line."""

from __future__ import annotations

import json
import os
import shutil
import stat

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxuam.runtime.runio import (
    PRETRAINED_DIR,
    RunError,
    atomic_write_bytes,
    atomic_write_text,
    load_policy_dir,
    write_csv,
    write_json,
)


@pytest.fixture
def umask():
    """Set the process umask for one test and restore the old one afterwards."""
    old = os.umask(0o022)
    try:
        yield lambda mask: os.umask(mask)
    finally:
        os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_write_honours_umask_022(tmp_path, umask):
    umask(0o022)
    target = tmp_path / "policy.json"
    atomic_write_bytes(target, b"{}\n")
    assert target.read_bytes() == b"{}\n"
    assert _mode(target) == 0o644  # tempfile.mkstemp alone gives 0o600


@pytest.mark.parametrize("mask, expected", [(0o077, 0o600), (0o002, 0o664), (0o027, 0o640)])
def test_atomic_write_follows_whatever_the_umask_is(tmp_path, umask, mask, expected):
    umask(mask)
    target = tmp_path / "metrics.csv"
    atomic_write_text(target, "a,b\n1,2\n")
    assert _mode(target) == expected
    assert os.umask(mask) == mask  # writing did not change the umask


def test_atomic_write_replaces_and_leaves_no_temporary_file(tmp_path, umask):
    umask(0o022)
    target = tmp_path / "config.json"
    write_json(target, {"a": 1})
    write_json(target, {"a": 2})
    assert target.read_text() == '{\n  "a": 2\n}\n'
    assert _mode(target) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


def test_failed_write_keeps_the_old_file_and_removes_the_temporary(tmp_path, umask):
    umask(0o022)
    target = tmp_path / "policy.msgpack"
    atomic_write_bytes(target, b"old")
    with pytest.raises(TypeError):
        atomic_write_bytes(target, "not bytes")  # type: ignore[arg-type]
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.msgpack"]


# ------------------------------------------------------------ policy files from anywhere ------

_JSON_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**12, 10**12),
                          st.floats(allow_nan=False), st.text(max_size=8))
_JSON = st.recursive(_JSON_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=4), inner, max_size=3)),
    max_leaves=8)
_WIDTHS = st.one_of(st.integers(-2, 5000), st.sampled_from([32, 64, 128]), _JSON)


def _shipped_meta() -> dict:
    return json.loads((PRETRAINED_DIR / "policy.json").read_text())


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(hidden=st.one_of(st.lists(_WIDTHS, max_size=10), _JSON),
       features=st.one_of(_WIDTHS, st.just(32)), norm=st.one_of(st.booleans(), _JSON),
       layout=st.one_of(st.sampled_from(["radar", "paper"]), _JSON), drop=st.booleans())
def test_any_network_description_is_loaded_or_refused_in_one_line(tmp_path_factory, hidden,
                                                                    features, norm, layout, drop):
    # Whatever a policy.json says of its network, loading it gives a policy (only when it
    # describes the shipped weights) or one RunError line: no other exception, no allocation.
    run = tmp_path_factory.mktemp("policy")
    shutil.copy(PRETRAINED_DIR / "policy.msgpack", run / "policy.msgpack")
    meta = {**_shipped_meta(), "hidden": hidden, "encoder_features": features, "obs_norm": norm,
            "obs_layout": layout}
    if drop:
        del meta["hidden"]
    (run / "policy.json").write_text(json.dumps(meta))
    try:
        policy = load_policy_dir(run)
    except RunError as err:
        assert "\n" not in str(err) and len(str(err)) < 600, str(err)
        return
    shipped = _shipped_meta()
    assert (list(policy.hidden), policy.net.features, policy.net.normalize, policy.obs_layout) == (
        shipped["hidden"], shipped["encoder_features"], shipped["obs_norm"], shipped["obs_layout"])


@pytest.mark.parametrize("changes, fragment", [
    ({"hidden": [-1, 128]}, "'hidden' widths must be integers in [1, 4096], got -1"),
    ({"hidden": [0]}, "got 0"),
    ({"hidden": []}, "'hidden' must be a list of 1 to 8"),
    ({"hidden": [128.0, 128]}, "got 128.0"),
    ({"hidden": [True, 128]}, "got True"),
    ({"encoder_features": 0}, "'encoder_features' must be an integer in [1, 4096]"),
    ({"encoder_features": "32"}, "got '32'"),
    ({"obs_norm": "no"}, "'obs_norm' must be true or false"),
    ({"hidden": [64, 64]}, "array of shape"),
])
def test_a_network_description_that_cannot_be_loaded_names_the_field(tmp_path, changes, fragment):
    shutil.copy(PRETRAINED_DIR / "policy.msgpack", tmp_path / "policy.msgpack")
    (tmp_path / "policy.json").write_text(json.dumps({**_shipped_meta(), **changes}))
    with pytest.raises(RunError) as err:
        load_policy_dir(tmp_path)
    assert fragment in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("data", [b"", b"\x00\x01garbage", b"\x81\xa6params\x80"])
def test_a_corrupt_policy_file_is_refused_in_one_line(tmp_path, data):
    (tmp_path / "policy.msgpack").write_bytes(data)
    shutil.copy(PRETRAINED_DIR / "policy.json", tmp_path / "policy.json")
    with pytest.raises(RunError, match="policy.msgpack") as err:
        load_policy_dir(tmp_path)
    assert "\n" not in str(err.value)


def test_a_history_whose_later_rows_log_a_new_metric_is_written_whole(tmp_path):
    # A run resumed by a version that logs one more column: the old rows leave it blank.
    write_csv(tmp_path / "m.csv", [{"chunk": 1, "eval_score": 0.5},
                                   {"chunk": 2, "eval_score": 0.6, "eval_margin": -0.1}])
    assert (tmp_path / "m.csv").read_text().splitlines() == [
        "chunk,eval_score,eval_margin", "1,0.5,", "2,0.6,-0.1"]
