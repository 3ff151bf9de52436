"""One option check for every registered method (kelvinnet.solve): an unknown or
inapplicable option is a ValueError naming it, raised before the method runs."""

import pytest

import kelvinnet as kn
from kelvinnet.solve import method_options

SCENE = kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0), t_end=1.0)


def _refuse_to_run(monkeypatch, method):
    """The method itself must never be reached: the check comes first."""
    def ran(*args, **kwargs):
        pytest.fail(f"method {method!r} ran despite a bad option")
    monkeypatch.setitem(kn.METHODS, method, ran)


@pytest.mark.parametrize("method", sorted(kn.METHODS))
def test_an_unknown_option_is_a_value_error_naming_it(method, monkeypatch):
    _refuse_to_run(monkeypatch, method)
    with pytest.raises(ValueError, match="no_such_option"):
        kn.solve(SCENE, method, t_eval=[0.0, 1.0], no_such_option=1)


@pytest.mark.parametrize("method", sorted(kn.METHODS))
def test_another_methods_option_is_refused_by_name(method, monkeypatch):
    own = set(method_options(method)[0])
    foreign = sorted({o for m in kn.METHODS for o in method_options(m)[0]} - own)
    assert foreign, "every method should lack some other method's option"
    _refuse_to_run(monkeypatch, method)
    for option in foreign:
        with pytest.raises(ValueError, match=rf"\b{option}\b"):
            kn.solve(SCENE, method, t_eval=[0.0, 1.0], **{option: 1})


@pytest.mark.parametrize("method", sorted(kn.METHODS))
def test_atol_is_refused_where_it_does_not_apply(method, monkeypatch):
    if method_options(method)[1]:  # an adaptive method takes atol
        return
    _refuse_to_run(monkeypatch, method)
    with pytest.raises(ValueError, match="atol"):
        kn.solve(SCENE, method, atol=1e-9, t_eval=[0.0, 1.0])


def test_the_fixed_step_methods_are_the_ones_that_refuse_atol():
    fixed = sorted(m for m in kn.METHODS if not method_options(m)[1])
    assert fixed == ["recursion", "volterra"]


@pytest.mark.parametrize("method, options", [
    ("ida", {"linsolver": "sparse"}), ("volterra", {"dt": 0.5}), ("recursion", {"dt": 0.5}),
    ("reduced", {"integrator": "RK45"})])
def test_each_method_still_takes_its_own_options(method, options):
    sol = kn.solve(SCENE, method, t_eval=[0.0, 1.0], **options)
    assert isinstance(sol.stats, kn.SolveStats) and sol.stats.steps > 0
