"""The owner of ``ablation_atoms.npz``: round trip, ordering by effect, and refusals that name the file."""

import numpy as np
import pytest

from evidence.artifacts.causal_effects import CausalEffectsFile, read_causal_effects, write_causal_effects
from evidence.artifacts.npzio import write_npz
from evidence.errors import ArtifactError


def _effects(V=4, K=10, S=3, R=5):
    rng = np.random.default_rng(0)
    return CausalEffectsFile(
        atoms=np.array([7, 2, 5, 0][:V]), random=np.array([False, False, True, True][:V]),
        scores=rng.random(K), removal_effect=np.array([0.5, np.nan, 0.9, 0.5][:V]),
        removal_ci=rng.random((V, 2)), removal_per_corner=rng.random((V, 4)), removal_samples=rng.random((R, V)),
        scrub_effect=rng.random(V), scrub_ci=rng.random((V, 2)), scrub_per_corner=rng.random((V, 4)),
        scrub_samples=rng.random((R, V)), scrub_values=rng.random((V, S)),
        scrub_reference=np.array([[1, 0, 0], [1, 0, 0], [2, 2, 1], [-1, -1, -1]][:V]))


def test_round_trip_and_top_by_effect(tmp_path):
    e = _effects()
    write_causal_effects(tmp_path, e)
    back = read_causal_effects(tmp_path)
    for k in ("atoms", "random", "scores", "removal_samples", "scrub_reference"):
        np.testing.assert_array_equal(getattr(back, k), getattr(e, k))
    # largest effect first, a tie broken by the atom id, the NaN effect last
    assert back.top_by_effect(4).tolist() == [5, 0, 7, 2]
    assert back.top_by_effect(2).tolist() == [5, 0]
    assert back.n_atoms == 10


def test_missing_file_says_why(tmp_path):
    with pytest.raises(ArtifactError, match="without its per-atom item"):
        read_causal_effects(tmp_path)


@pytest.mark.parametrize("key, value, match", [
    ("atoms", np.array([7, 2, 5, 12]), "atoms"),
    ("atoms", np.array([7, 2, 7, 0]), "measured twice"),
    ("removal_ci", np.zeros((4, 3)), "removal_ci"),
    ("scrub_reference", np.array([[1, 0, 0], [1, 0, 0], [2, 2, 3], [0, 0, 0]]), "scrub_reference"),
])
def test_bad_arrays_are_refused_by_name(tmp_path, key, value, match):
    e = _effects()
    data = {k: getattr(e, k) for k in e.__dataclass_fields__}
    data[key] = value
    write_npz(tmp_path / "ablation_atoms.npz", data)
    with pytest.raises(ArtifactError, match=match) as exc:
        read_causal_effects(tmp_path)
    assert "ablation_atoms.npz" in str(exc.value)
