"""Save/load: JSON + npz, no pickle, exact round trip, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from bayes_ccr.ccr import BayesianCCR, ModelFormatError
from bayes_ccr.ccr.experts import PolyExpert

POLY5 = {"expert": "poly", "expert_params": {"degree": 5}}


@pytest.fixture(scope="module", params=["xgboost", "forest", "softmax"])
def saved(request, step_train, tmp_path_factory):
    gp = {"max_iter": 60} if request.param == "softmax" else {"n_estimators": 30}
    model = BayesianCCR(
        gate=request.param, gate_params=gp, em_iter=2, random_state=0, **POLY5
    ).fit(*step_train)
    path = tmp_path_factory.mktemp(request.param) / "model"
    model.save(path)
    return model, path


def test_round_trip_predictions_identical(saved, step_test):
    model, path = saved
    back = BayesianCCR.load(path)
    X = step_test[0]
    a, b = model.predict_dist(X), back.predict_dist(X)
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.variances, b.variances)
    assert back.get_params() == model.get_params()
    assert back.loglik_history_ == model.loglik_history_
    assert back.n_clusters_ == model.n_clusters_


def test_files_are_data_only(saved):
    _, path = saved
    assert sorted(p.name for p in path.iterdir()) == ["arrays.npz", "model.json"]
    with np.load(path / "arrays.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def _edit_json(path, fn):
    doc = json.loads((path / "model.json").read_text())
    fn(doc)
    (path / "model.json").write_text(json.dumps(doc))


def _copy(path, tmp_path):
    import shutil

    dst = tmp_path / "copy"
    shutil.copytree(path, dst)
    return dst


def test_other_version_raises(saved, tmp_path):
    p = _copy(saved[1], tmp_path)
    _edit_json(p, lambda d: d.update(format_version=99))
    with pytest.raises(ModelFormatError, match="format version 99"):
        BayesianCCR.load(p)


def test_tampered_meta_raises(saved, tmp_path):
    p = _copy(saved[1], tmp_path)
    _edit_json(p, lambda d: d["meta"]["scaler"]["min"].__setitem__(0, 0.123))
    with pytest.raises(ModelFormatError, match="meta sha256"):
        BayesianCCR.load(p)


def test_tampered_arrays_raise(saved, tmp_path):
    p = _copy(saved[1], tmp_path)
    with np.load(p / "arrays.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    key = next(k for k in arrays if k.startswith("expert0."))
    arrays[key] = arrays[key] + 1e-9
    np.savez(p / "arrays.npz", **arrays)
    with pytest.raises(ModelFormatError, match="arrays sha256"):
        BayesianCCR.load(p)


def test_missing_and_foreign_files_raise(saved, tmp_path):
    with pytest.raises(ModelFormatError, match=r"model\.json is missing"):
        BayesianCCR.load(tmp_path / "nowhere")
    p = _copy(saved[1], tmp_path)
    (p / "arrays.npz").unlink()
    with pytest.raises(ModelFormatError, match=r"arrays\.npz is missing"):
        BayesianCCR.load(p)
    q = tmp_path / "foreign"
    q.mkdir()
    (q / "model.json").write_text('{"format": "something else"}')
    np.savez(q / "arrays.npz", a=np.zeros(1))
    with pytest.raises(ModelFormatError, match="not a saved"):
        BayesianCCR.load(q)


def test_unfitted_or_custom_model_cannot_be_saved(step_train, tmp_path):
    with pytest.raises(NotFittedError):
        BayesianCCR(**POLY5).save(tmp_path / "a")
    custom = BayesianCCR(expert=PolyExpert, n_clusters=2, random_state=0)
    custom.fit(*step_train)
    with pytest.raises(ValueError, match="custom"):
        custom.save(tmp_path / "b")


FORMAT3 = Path(__file__).parent / "data" / "format3"


@pytest.mark.parametrize(
    "name",
    ["softmax_gp_mondrian", "xgboost_poly_conformal", "forest_sparse_gp_blocked_cv"],
)
def test_format_3_models_load_with_the_same_mixture(name) -> None:  # type: ignore[no-untyped-def]
    """Models written by the code before ``state()`` (data/format3/make_format3.py)
    give the mixture they gave when saved (to rounding: another CPU's exp and
    BLAS kernels move the last bits, 7e-15 relative measured on a second machine;
    a parameter loaded wrongly moves them by far more)."""
    path = FORMAT3 / f"v3_{name}"
    est = BayesianCCR.load(path)
    ref = np.load(path / "expected.npz")
    d = est.predict_dist(ref["X"])
    np.testing.assert_allclose(d.weights, ref["weights"], rtol=1e-12, atol=0)
    # The sparse GP's numpy path also reorders its arithmetic (issue 15, 2e-13
    # relative).
    np.testing.assert_allclose(d.means, ref["means"], rtol=1e-11, atol=0)
    np.testing.assert_allclose(d.variances, ref["variances"], rtol=1e-11, atol=0)
    # Negative control: a gate temperature loaded 1e-9 off fails the tolerance.
    est.gate_temperature_ *= 1.0 + 1e-9
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(
            est.predict_dist(ref["X"]).weights, ref["weights"], rtol=1e-12, atol=0
        )


def test_format_1_model_loads_like_its_format_2_twin(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Format 1 is format 2 without the ``recalibration`` block (io.READ_VERSIONS):
    the format-2 fixture rewritten as version 1 loads with the same mixture."""
    import hashlib
    import shutil

    src = Path(__file__).parent / "data" / "format2" / "v2_plain"
    dst = tmp_path / "v1"
    shutil.copytree(src, dst)
    doc = json.loads((dst / "model.json").read_text())
    meta = doc["meta"]
    del meta["recalibration"]
    for k in ("recalibration", "recalibration_fraction"):
        meta["params"].pop(k, None)
    doc["format_version"] = 1
    text = json.dumps(meta, sort_keys=True, allow_nan=False)
    doc["meta_sha256"] = hashlib.sha256(text.encode()).hexdigest()
    (dst / "model.json").write_text(json.dumps(doc))
    X = np.load(src / "expected.npz")["X"]
    a = BayesianCCR.load(src).predict_dist(X)
    old = BayesianCCR.load(dst)
    b = old.predict_dist(X)
    np.testing.assert_array_equal(a.weights, b.weights)
    np.testing.assert_array_equal(a.means, b.means)
    np.testing.assert_array_equal(a.variances, b.variances)
    assert old.calibration_["method"] is None
