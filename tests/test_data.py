"""LASA loading, preprocessing, stacking and the Dataset type."""

import numpy as np
import pytest

from ncds_drake.data import Dataset, Scaling, lasa_names, load_dataset, load_lasa, preprocess
from ncds_drake.errors import NCDSError


def test_all_thirty_shapes_by_name():
    names = lasa_names()
    assert len(names) == 30
    for n in ("Angle", "Sine", "Sharpc", "Line", "Multi_Models_1"):
        assert n in names


def test_unknown_shape_lists_valid_names():
    with pytest.raises(NCDSError, match="unknown LASA shape 'Angel'.*Angle"):
        load_lasa("Angel")
    with pytest.raises(NCDSError, match="expected .lasa:NAME.*panda-v"):
        load_dataset("kit:walk")


@pytest.mark.parametrize("name", ["Angle", "Sharpc", "Multi_Models_1"])
def test_preprocessing_only_the_target_is_at_rest(name):
    ds = load_lasa(name)
    assert ds.n_demos == 7 and ds.dim == 2 and ds.units == "mm"
    for p, v in zip(ds.positions, ds.velocities):
        np.testing.assert_allclose(p[-1], ds.target, atol=1e-12)
        speed = np.linalg.norm(v, axis=1)
        assert speed[-1] == 0.0
        assert speed[:-1].min() > 0.0


@pytest.mark.parametrize("names", [["Angle", "Sine"], ["Angle", "Sine", "Line", "Sharpc"]])
def test_stacked_lasa(names):
    ds = load_dataset("lasa:" + ",".join(names))
    assert ds.dim == 2 * len(names)
    single = [load_lasa(n) for n in names]
    np.testing.assert_allclose(ds.target, np.concatenate([s.target for s in single]))
    for p, v, t in zip(ds.positions, ds.velocities, ds.times):
        # velocities stay the time derivative of the stacked positions
        fd = np.gradient(p, t, axis=0)[5:-5]
        scale = np.abs(v).max()
        assert np.median(np.abs(fd - v[5:-5])) < 0.02 * scale


def _demo(T, D=2):
    t = np.linspace(0, 1, T)
    p = np.stack([np.linspace(1, 0, T)] * D, axis=1)
    return p, np.gradient(p, t, axis=0) if T > 1 else np.zeros_like(p), t


def test_dataset_rejects_bad_demonstrations():
    p, v, t = _demo(1)
    with pytest.raises(NCDSError, match="at least 2"):
        Dataset("one", [p], [v], [t], target=np.zeros(2))
    with pytest.raises(NCDSError, match="no demonstrations"):
        Dataset("empty", [], [], [], target=np.zeros(2))
    p, v, t = _demo(10)
    p[3, 0] = np.nan
    with pytest.raises(NCDSError, match="NaN or inf"):
        Dataset("nan", [p], [v], [t], target=np.zeros(2))
    p, v, t = _demo(10)
    with pytest.raises(NCDSError, match="shape"):
        Dataset("shape", [p], [v[:, :1]], [t], target=np.zeros(2))
    # a rotation-vector triple that does not fit the coordinates (found by tests/test_fuzz.py
    # as a skill file that loaded with orientation [0] on a 2-D dataset)
    for bad in ([0], [-1], [0, 1]):
        with pytest.raises(NCDSError, match=r"orientation holds the start of each rotation-vector triple.*got \["):
            Dataset("orientation", [p], [v], [t], target=np.zeros(2), orientation=bad)


def test_preprocess_refuses_to_drop_everything():
    p, v, t = _demo(5)
    with pytest.raises(NCDSError, match="fewer than 2 samples"):
        preprocess(Dataset("short", [p], [v], [t], target=np.zeros(2)), drop_first=4)


def test_scaling_round_trip_and_identity():
    ds = load_lasa("Line")
    s = Scaling.fit(ds)
    x, _ = ds.stacked()
    y = s.to_model(x)
    assert np.abs(y).max() == pytest.approx(1.0)
    np.testing.assert_allclose(s.from_model(y), x, atol=1e-10)
    assert Scaling.identity(2).scale == 1.0


def test_dataset_round_trips_through_arrays():
    ds = load_lasa("Sine")
    back = Dataset.from_arrays(ds.to_arrays())
    assert back.n_demos == ds.n_demos and back.name == ds.name
    for a, b in zip(ds.positions, back.positions):
        np.testing.assert_array_equal(a, b)


def test_dataset_specs_for_the_latent_sets():
    assert load_dataset("lasa4d").dim == 4 and load_dataset("lasa8d").dim == 8
    assert load_dataset("lasa8d").name == "lasa8d"
    big = load_dataset("lasa44")
    assert big.dim == 44 and big.n_demos == 7
    assert load_dataset("lasa4d:Line,Sine").name == "lasa4d:Line,Sine"
    with pytest.raises(NCDSError, match="lasa8d stacks 4 LASA shapes; got 2"):
        load_dataset("lasa8d:Angle,Sine")
    with pytest.raises(NCDSError, match="pose takes two LASA shapes"):
        load_dataset("pose:Angle")
    assert load_dataset("pose").orientation == (3,) and load_dataset("panda-v").dim == 7


def test_stacked_velocities_use_each_demos_own_interval():
    ds = load_dataset("lasa:Angle,Sine")
    for p, v, t in zip(ds.positions, ds.velocities, ds.times):
        fd = np.gradient(p, t, axis=0)[5:-5]
        rel = np.linalg.norm(fd - v[5:-5], axis=1) / np.linalg.norm(v[5:-5], axis=1).clip(1e-9)
        assert np.median(rel) < 0.02
