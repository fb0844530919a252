"""Property-based tests of every input file (issue 16 item 4), with Hypothesis (derandomized: the
same examples on every run, so a failure reproduces): generated mutations of the paper scenario,
of the design YAML and of a gain artifact are each accepted with finite values, or refused with the
loader's own error naming what is wrong; never another exception, never a numpy warning.
(Message bytes are fuzzed in test_cdr.py: truncated and garbage samples.)"""
import copy
import dataclasses
import math
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hybrid_team_control.artifact import ArtifactError, load_artifact, write_artifact
from hybrid_team_control.control.pdc import PDCLaw
from hybrid_team_control.runtime.scenario import ScenarioError, load_scenario

pytestmark = pytest.mark.slow
SMALL = Path("tests/data/scenario_small.yaml")         # 2 teams, a short path: 500 loads in well under a minute
PAPER = Path("ros_ws/src/hybrid_team_control/scenarios/paper.yaml")   # (300 mutations of it: test_scenario.py)
DESIGN = Path("design/paper.yaml")
GAIN = Path("design/gains/follower_hinf.npz")


def fuzz(n: int):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-10**20, max_value=10**20),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([1e308, -1e308, 1e-320, -0.0, 1e6 + 1]),
    st.text(max_size=8))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                      max_leaves=8)


def _paths(d, path=()):
    """Every key path of a nested config (mappings and lists), leaves and inner nodes."""
    yield path
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _paths(v, path + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _paths(v, path + (i,))


def _mutate(base, draw_ops):
    cfg = copy.deepcopy(base)
    for path, op, value in draw_ops:
        if not path:
            continue
        node = cfg
        try:
            for k in path[:-1]:
                node = node[k]
            if op == "set":
                node[path[-1]] = value
            elif op == "delete" and isinstance(node, dict):
                node.pop(path[-1], None)
            elif op == "add" and isinstance(node, dict):
                node["unexpected_key"] = value
        except (KeyError, IndexError, TypeError):
            pass                               # an earlier mutation removed the path
    return cfg


def _ops(base):
    return st.lists(st.tuples(st.sampled_from(list(_paths(base))), st.sampled_from(["set", "set", "delete", "add"]),
                              values), min_size=1, max_size=3)


def _finite_numbers(d) -> bool:
    if isinstance(d, bool) or d is None or isinstance(d, str):
        return True
    if isinstance(d, (int, float)):
        return math.isfinite(d)
    if isinstance(d, dict):
        return all(_finite_numbers(v) for v in d.values())
    if isinstance(d, (list, tuple)):
        return all(_finite_numbers(v) for v in d)
    return True


SCENARIO = yaml.safe_load(SMALL.read_text())


@fuzz(500)
@given(_ops(SCENARIO))
def test_generated_scenarios_are_loaded_with_finite_values_or_refused(ops):
    cfg = _mutate(SCENARIO, ops)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            sc = load_scenario(SMALL, check_gain_files=False, text=yaml.safe_dump(cfg))
        except ScenarioError as exc:
            assert str(SMALL.resolve()) in str(exc) or str(SMALL) in str(exc), str(exc)   # names the file
            return
    assert _finite_numbers(sc.raw) and _finite_numbers(dataclasses.asdict(sc.config))
    assert sc.agents and sc.n_steps >= 1 and sc.control_period > 0


DESIGN_CFG = yaml.safe_load(DESIGN.read_text())


@fuzz(150)
@given(_ops(DESIGN_CFG))
def test_generated_design_files_are_read_or_refused_naming_the_file(ops):
    from hybrid_team_control.design.pipeline import load_design
    cfg = _mutate(DESIGN_CFG, ops)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "design.yaml"
        p.write_text(yaml.safe_dump(cfg))
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                out = load_design(p)
            except ValueError as exc:
                assert str(p) in str(exc), str(exc)
                return
    assert _finite_numbers(dataclasses.asdict(out))


ARRAYS = load_artifact(GAIN)
KEYS = sorted(ARRAYS)
bad_arrays = st.one_of(
    st.just(np.array(np.nan)), st.just(np.array("text")), st.just(np.zeros((0,))), st.just(np.zeros((2, 2))),
    st.just(np.full((3, 3, 3), np.inf)), st.just(np.array([1, 2, 3])), st.just(np.array(7)),
    st.integers(-5, 40).map(lambda n: np.arange(n)))


@fuzz(150)
@given(st.lists(st.tuples(st.sampled_from(KEYS), st.sampled_from(["replace", "delete", "nan", "shrink"]), bad_arrays),
                min_size=1, max_size=3))
def test_corrupted_gain_artifacts_are_refused_or_give_finite_controls(edits):
    a = dict(ARRAYS)
    for key, op, arr in edits:
        if key not in a:
            continue
        if op == "delete":
            del a[key]
        elif op == "replace":
            a[key] = arr
        elif op == "nan" and a[key].dtype.kind == "f" and a[key].size:
            v = a[key].copy()
            v.flat[0] = np.nan
            a[key] = v
        elif op == "shrink" and a[key].ndim >= 1 and a[key].shape[0] > 1:
            a[key] = a[key][:-1]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "follower_hinf.npz"
        write_artifact(p, a)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                law = PDCLaw(p)
            except ValueError as exc:                   # ArtifactError, StaleGains: a ValueError naming the file
                assert str(p) in str(exc) or isinstance(exc, ArtifactError), str(exc)
                return
            e = np.random.default_rng(0).uniform(-0.05, 0.05, law.n)
            u = law(e)
    assert np.all(np.isfinite(u)) and u.shape == (law.K.shape[1],)
