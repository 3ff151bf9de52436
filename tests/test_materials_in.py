"""Materials from measurements: Prony fits (NNLS), Prony tables in and out, master curves.

References are independent of the fit: the data are generated from a known spectrum by
its closed-form moduli, and errors are recomputed here from those formulas.
"""

import numpy as np
import pytest

import kelvinnet as kn

W = np.logspace(-3, 2, 61)  # 5 decades; per_decade=2 puts taus at 10^(k/2), 1e-2..1e3


def known_on_grid():
    """A spectrum whose taus are 5 of the 11 grid points of W at two per decade."""
    taus = 10.0 ** np.array([-1.5, -0.5, 0.0, 1.0, 2.5])
    return kn.Prony(taus, gamma0=0.15, gammas=[0.1, 0.3, 0.05, 0.25, 0.15], modulus=7.0)


def test_fit_to_moduli_of_a_known_spectrum_recovers_it():
    spec = known_on_grid()
    fit = kn.Prony.fit(omega=W, storage=spec.storage(W), loss=spec.loss(W), per_decade=2)
    # the grid held the true taus; the zero-weight ones must have been dropped
    np.testing.assert_allclose(fit.taus, spec.taus, rtol=1e-12)
    np.testing.assert_allclose(fit.gammas, spec.gammas, rtol=1e-6)
    assert abs(fit.modulus - spec.modulus) <= 1e-6 * spec.modulus
    w = np.logspace(-3, 2, 997)  # between the data points too
    assert np.max(np.abs(fit.storage(w) / spec.storage(w) - 1)) <= 1e-6
    assert np.max(np.abs(fit.loss(w) / spec.loss(w) - 1)) <= 1e-6


def test_fit_with_given_taus_recovers_the_paper_spectrum():
    spec = kn.Prony.paper()
    w = np.logspace(-4, 1, 80)
    fit = kn.Prony.fit(omega=w, storage=spec.storage(w), loss=spec.loss(w),
                       taus=np.concatenate([spec.taus, [0.5, 2000.0]]))
    assert fit.n_arms == 6
    assert np.max(np.abs(fit.storage(w) / spec.storage(w) - 1)) <= 1e-6
    assert np.max(np.abs(fit.loss(w) / spec.loss(w) - 1)) <= 1e-6


def test_off_grid_spectrum_error_falls_with_terms_per_decade():
    """The paper's taus 3^n are on no decade grid: the fit converges as the grid refines
    (non-negative Debye sums cannot represent an off-grid peak exactly)."""
    spec = kn.Prony.paper()
    w = np.logspace(-4, 1, 80)
    data = dict(omega=w, storage=spec.storage(w), loss=spec.loss(w))
    errors = [kn.Prony.fit(**data, per_decade=p).fit_error(**data).max for p in (1, 2, 4)]
    assert errors[0] > errors[1] > errors[2] and errors[2] < 2e-3
    assert errors[0] / errors[2] > 10


def test_fit_to_a_relaxation_curve():
    spec = known_on_grid()
    t = np.logspace(-2, 3, 51)
    fit = kn.Prony.fit(t=t, relaxation=spec.relaxation(t), per_decade=2)
    tt = np.logspace(-2, 3, 400)
    assert np.max(np.abs(fit.relaxation(tt) / spec.relaxation(tt) - 1)) <= 1e-6


def test_tolerance_raises_or_passes():
    spec = kn.Prony.paper()
    w = np.logspace(-4, 1, 80)
    data = dict(omega=w, storage=spec.storage(w), loss=spec.loss(w))
    coarse = kn.Prony.fit(**data, n_terms=2)
    err = coarse.fit_error(**data)
    # the error reported is the one stated: recompute it from the closed forms
    E = np.hypot(spec.storage(w), spec.loss(w))
    mine = np.hypot(coarse.storage(w) - spec.storage(w), coarse.loss(w) - spec.loss(w)) / E
    np.testing.assert_allclose(err.relative, mine, rtol=1e-12)
    with pytest.raises(ValueError, match="tolerance=0.001 not met"):
        kn.Prony.fit(**data, n_terms=2, tolerance=1e-3)
    assert kn.Prony.fit(**data, n_terms=2, tolerance=1.01 * err.max).n_arms == coarse.n_arms


def test_bad_measurements_name_the_parameter():
    w = np.logspace(-1, 1, 5)
    good = dict(omega=w, storage=np.ones(5), loss=np.ones(5))
    for key, bad in (("omega", -w), ("storage", np.r_[1, 1, 0, 1, 1.0]), ("loss", -np.ones(5))):
        with pytest.raises(ValueError, match=f"^{key}.*non-positive"):
            kn.Prony.fit(**{**good, key: bad})
    with pytest.raises(ValueError, match="t has a negative"):
        kn.Prony.fit(t=[-1.0, 1.0], relaxation=[1.0, 1.0])
    with pytest.raises(ValueError, match="either t= and relaxation="):
        kn.Prony.fit(t=w, storage=np.ones(5))
    with pytest.raises(ValueError, match="one value per point"):
        kn.Prony.fit(omega=w, storage=np.ones(4), loss=np.ones(5))


def test_prony_table_round_trip_and_pandas(tmp_path):
    pd = pytest.importorskip("pandas")
    spec = kn.Prony([0.3, 4.0, 50.0], gamma0=0.2, gammas=[0.5, 0.2, 0.1], modulus=3.5)
    path = spec.to_csv(tmp_path / "prony.csv")
    back = kn.Prony.read_csv(path)
    np.testing.assert_array_equal(back.taus, spec.taus)
    np.testing.assert_allclose(back.gammas, spec.gammas, rtol=1e-15)
    assert back.gamma0 == pytest.approx(spec.gamma0, rel=1e-15)
    assert back.modulus == pytest.approx(spec.modulus, rel=1e-15)
    df = pd.read_csv(path)
    assert list(df.columns) == ["tau_i", "weight_i", "modulus_i"]
    assert np.isinf(df.tau_i[0]) and df.weight_i[0] == spec.gamma0
    assert df.modulus_i.sum() == pytest.approx(spec.modulus, rel=1e-14)


def test_reads_pyvisco_prony_output_as_it_is(tmp_path):
    """pyvisco's writer (out.to_csv with index_label 'i'): a units row, terms from the
    longest tau down, E_0 repeated, alpha_i = E_i / E_0."""
    pd = pytest.importorskip("pandas")
    tau = np.array([100.0, 10.0, 1.0, 0.1])
    alpha = np.array([0.1, 0.2, 0.3, 0.15])
    df = pd.DataFrame({"tau_i": tau, "alpha_i": alpha, "E_0": 2000.0, "E_i": 2000.0 * alpha})
    df.index += 1
    units = {"tau_i": "s", "alpha_i": "-", "E_0": "MPa", "E_i": "MPa"}
    df.columns = pd.MultiIndex.from_tuples([(c, units[c]) for c in df.columns],
                                           names=["i", "-"])
    df.to_csv(tmp_path / "prony_terms.csv", index=True)
    spec = kn.Prony.read_csv(tmp_path / "prony_terms.csv")
    np.testing.assert_allclose(spec.taus, tau[::-1])
    np.testing.assert_allclose(spec.gammas, alpha[::-1], rtol=1e-14)
    assert spec.modulus == 2000.0 and spec.gamma0 == pytest.approx(1 - alpha.sum())


def test_bad_prony_tables_name_the_file(tmp_path):
    path = tmp_path / "neg.csv"
    path.write_text("tau_i,weight_i,modulus_i\ninf,0.5,1\n1.0,0.7,1.4\n2.0,-0.2,-0.4\n")
    with pytest.raises(ValueError, match=r"neg\.csv', line 4: weight_i = -0.2 is negative"):
        kn.Prony.read_csv(path)
    path.write_text("tau_i,weight_i\n1.0,0.5\n")
    with pytest.raises(ValueError, match="relative weights only: give modulus="):
        kn.Prony.read_csv(path)
    assert kn.Prony.read_csv(path, modulus=2.0).gamma0 == 0.5
    path.write_text("tau,weight\n1.0,0.5\n")
    with pytest.raises(ValueError, match="no tau_i column"):
        kn.Prony.read_csv(path)
    with pytest.raises(ValueError, match="does not exist"):
        kn.Prony.read_csv(tmp_path / "missing.csv")


MEASURED = "pyvisco_eplexor_master.csv"
#: the stated error of the fit to the measured curve (docs/data.md): every point's
#: |E*| within 15 %, and within 1.5 x the curve's own point-to-point scatter in rms
STATED_MAX = 0.15


def test_fit_to_a_measured_master_curve_is_within_the_stated_error():
    curve = kn.MasterCurve.read_csv(kn.example_path(MEASURED))
    assert curve.kind == "frequency" and curve.omega.size == 210 and curve.modulus_unit == "MPa"
    spec = curve.fit(per_decade=2, tolerance=STATED_MAX)
    w, Es, El = curve.omega, curve.storage, curve.loss
    rel = np.hypot(spec.storage(w) - Es, spec.loss(w) - El) / np.hypot(Es, El)
    assert rel.max() <= STATED_MAX
    # the curve's own scatter: each point against the mean of its neighbours (log |E*|)
    logE = np.log(np.hypot(Es, El))
    scatter = np.sqrt(np.mean((logE[1:-1] - (logE[:-2] + logE[2:]) / 2) ** 2))
    assert np.sqrt(np.mean(rel**2)) <= 1.5 * scatter
    assert spec.modulus > Es.max() and spec.gamma0 * spec.modulus < Es.min()


def test_bad_master_curves_name_the_file(tmp_path):
    path = tmp_path / "dma.csv"
    path.write_text("f,E_stor,E_loss\nHz,MPa,MPa\n1,10,1\n0,11,1\n")
    with pytest.raises(ValueError, match=r"omega \(in .*dma\.csv\) has a non-positive"):
        kn.MasterCurve.read_csv(path)
    path.write_text("f,E_stor,E_loss\n1,10,1\n2,-11,1\n")
    with pytest.raises(ValueError, match=r"storage \(in .*dma\.csv\) has a non-positive"):
        kn.MasterCurve.read_csv(path)
    path.write_text("f,E_stor,E_loss\n1,10,1\n2,x,1\n")
    with pytest.raises(ValueError, match=r"dma\.csv', line 3, column 'E_stor'"):
        kn.MasterCurve.read_csv(path)
    path.write_text("freq,storage\n1,10\n2,11\n")
    with pytest.raises(ValueError, match=r"dma\.csv': need columns"):
        kn.MasterCurve.read_csv(path)


def test_fit_figure(tmp_path):
    from kelvinnet.app.fitplot import plot_fit
    curve = kn.MasterCurve.read_csv(kn.example_path(MEASURED))
    out = plot_fit(curve, curve.fit(per_decade=2), tmp_path / "fit.png", tolerance=STATED_MAX)
    assert out.stat().st_size > 10_000
