"""The pinocchio human model: sizes, geometry, anatomical signs, exact Jacobian, IK."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from kinect_eval.errors import ModelError
from kinect_eval.fusion.kinematics import build_model, inverse_kinematics
from kinect_eval.fusion.model import load_model
from kinect_eval.io.resources import read_toml, resolve_data_file


@pytest.fixture(scope="module")
def model():
    return load_model()


def _pose(model, rng, scale=0.4):
    """A generic pose: random angles within limits, elbows and knees flexed."""
    x = model.default_x.copy()
    sl = model.angle_slice
    x[sl] = rng.uniform(-scale, scale, model.n_angles)
    for n in ("elbow_flexion_r", "elbow_flexion_l", "knee_flexion_r", "knee_flexion_l"):
        x[model.index(n)] = rng.uniform(0.4, 1.2)
    x[: model.n_root] = rng.uniform(-1, 1, model.n_root)
    x[model.length_slice] += rng.uniform(-0.01, 0.01, model.n_lengths)
    x[~model.observable] = 0.0
    return np.clip(x, model.lower, model.upper)


def test_sizes_match_the_paper(model):
    assert model.n_root == 3 and model.n_angles == 31 and model.n_lengths == 12
    assert model.n_state == 46
    assert len(model.point_names) == 18
    assert set(model.point_names) == {
        "spine_base", "spine_mid", "neck", "head", "shoulder_l", "shoulder_r", "elbow_l",
        "elbow_r", "wrist_l", "wrist_r", "hip_l", "hip_r", "knee_l", "knee_r", "ankle_l",
        "ankle_r", "foot_l", "foot_r",
    }
    # 3 root + 31 revolute + 21 length joints (9 symmetric lengths drive two each)
    assert model.pin_model.nq == 55
    assert len(model.dof_table) == 46


def test_M_maps_every_joint_to_one_state(model):
    M = model.M
    assert np.all(np.count_nonzero(M, axis=1) == 1)
    assert set(np.unique(np.abs(M[M != 0]))) == {1.0}
    per_state = np.count_nonzero(M, axis=0)
    assert np.all(per_state[: model.n_root + model.n_angles] == 1)
    lengths = dict(zip(model.length_names, per_state[model.length_slice], strict=True))
    assert lengths["lower_trunk"] == 1 and lengths["thigh"] == 2 and lengths["foot"] == 2


def test_neutral_pose_geometry(model):
    p = dict(zip(model.point_names, model.kinematics().positions(model.default_x), strict=True))
    L = dict(zip(model.length_names, model.default_x[model.length_slice], strict=True))
    np.testing.assert_allclose(p["spine_base"], 0, atol=1e-12)
    np.testing.assert_allclose(p["spine_mid"], [0, L["lower_trunk"], 0], atol=1e-12)
    np.testing.assert_allclose(p["neck"], [0, L["lower_trunk"] + L["upper_trunk"], 0],
                               atol=1e-12)
    # X anterior, Y superior, Z right: right joints at +Z, feet anterior of the ankles
    np.testing.assert_allclose(p["hip_r"], [0, -L["hip_drop"], L["pelvis_half_width"]],
                               atol=1e-12)
    np.testing.assert_allclose(p["hip_l"], [0, -L["hip_drop"], -L["pelvis_half_width"]],
                               atol=1e-12)
    np.testing.assert_allclose(p["foot_l"] - p["ankle_l"], [L["foot"], 0, 0], atol=1e-12)
    np.testing.assert_allclose(p["elbow_r"] - p["shoulder_r"], [0, -L["upper_arm"], 0],
                               atol=1e-12)


@pytest.mark.parametrize(
    ("angle", "point", "axis", "sign"),
    [
        ("knee_flexion_r", "ankle_r", 0, -1),  # knee flexion takes the ankle backwards
        ("hip_flexion_l", "knee_l", 0, +1),  # hip flexion takes the knee forwards
        ("elbow_flexion_l", "wrist_l", 0, +1),
        ("shoulder_abduction_r", "elbow_r", 2, +1),  # right arm out to the right (+Z)
        ("shoulder_abduction_l", "elbow_l", 2, -1),  # left arm out to the left
        ("hip_abduction_r", "knee_r", 2, +1),
        ("hip_abduction_l", "knee_l", 2, -1),
        ("lumbar_flexion", "spine_mid", 0, +1),  # bending forwards
        ("ankle_flexion_r", "foot_r", 1, +1),  # dorsiflexion lifts the toes
        ("lumbar_bending", "spine_mid", 2, +1),  # bending to the right
    ],
)
def test_anatomical_signs(model, angle, point, axis, sign):
    kin = model.kinematics()
    j = model.point_names.index(point)
    x = model.default_x.copy()
    p0 = kin.positions(x)[j]
    x[model.index(angle)] = 0.3
    p1 = kin.positions(x)[j]
    assert sign * (p1[axis] - p0[axis]) > 0.01


def test_jacobian_equals_finite_differences(model):
    rng = np.random.default_rng(3)
    kin = model.kinematics()
    for _ in range(3):
        x = _pose(model, rng)
        h, H = kin.evaluate(x)
        h, H = h.copy(), H.copy()
        np.testing.assert_allclose(h, kin.positions(x).ravel(), atol=1e-12)
        fd = np.zeros_like(H)
        eps = 1e-6
        for i in range(model.n_state):
            d = np.zeros(model.n_state)
            d[i] = eps
            fd[:, i] = (kin.evaluate(x + d)[0].copy() - kin.evaluate(x - d)[0].copy()) / (2 * eps)
        np.testing.assert_allclose(H, fd, atol=1e-7)
        # and equals pinocchio's own per-joint Jacobian (LOCAL_WORLD_ALIGNED, rows 0:3)
        np.testing.assert_allclose(H, kin.jacobian_local_world_aligned(x), atol=1e-12)


def test_positions_batch_equals_pinocchio_forward_kinematics(model):
    """The batched joint centres (compiled, from the joint Jacobians' prismatic axes) against
    pinocchio's own forward kinematics (oMi translations)."""
    import pinocchio as pin

    rng = np.random.default_rng(11)
    kin = model.kinematics()
    xs = np.stack([_pose(model, rng) for _ in range(4)])
    got = kin.positions_batch(xs)
    assert got.shape == (4, len(model.point_names), 3)
    data = kin._pm.createData()
    for x, g in zip(xs, got, strict=True):
        pin.forwardKinematics(kin._pm, data, kin.q_of(x))
        want = np.array([data.oMi[i].translation for i in kin._ids])
        np.testing.assert_allclose(g, want, atol=1e-12)


def test_active_subset_evaluator(model):
    rng = np.random.default_rng(4)
    x = _pose(model, rng)
    act = model.observable
    full = model.kinematics()
    h_full, H_full = (a.copy() for a in full.evaluate(x))
    sub = type(full)(model, act)
    h_sub, H_sub = sub.evaluate(x[act])
    np.testing.assert_allclose(h_sub, h_full, atol=1e-12)
    np.testing.assert_allclose(H_sub, H_full[:, act], atol=1e-12)


def test_observability(model):
    """Every observable state is seen by the 18 points at a generic pose; the one marked not
    observable (lumbar axial rotation) is exactly redundant with the thoracic joints."""
    rng = np.random.default_rng(5)
    x = _pose(model, rng)
    _, H = model.kinematics().evaluate(x)
    obs = H[:, model.observable]
    assert np.linalg.matrix_rank(obs, tol=1e-9) == obs.shape[1]
    assert np.linalg.matrix_rank(H, tol=1e-9) == obs.shape[1]
    assert list(np.array(model.state_names)[~model.observable]) == ["lumbar_rotation"]


def test_inverse_kinematics_recovers_a_pose(model):
    rng = np.random.default_rng(6)
    kin = model.kinematics()
    x_true = _pose(model, rng, scale=0.3)
    target = kin.positions(x_true)
    free = model.observable.copy()
    free[model.length_slice] = False
    x0 = model.default_x.copy()
    x0[model.length_slice] = x_true[model.length_slice]
    x, rms = inverse_kinematics(kin, target, x0, free=free)
    assert rms < 1e-6
    np.testing.assert_allclose(kin.positions(x), target, atol=1e-5)
    assert np.all(x >= model.lower) and np.all(x <= model.upper)


def test_model_table_errors():
    d = read_toml(resolve_data_file("models", "colombel2020_human"))
    bad = copy.deepcopy(d)
    bad["angles"][0]["parent"] = "nowhere"
    with pytest.raises(ModelError, match="undefined parent"):
        build_model(bad, "bad.toml")
    bad = copy.deepcopy(d)
    bad["angles"][1]["axis"] = "w"
    with pytest.raises(ModelError, match="axis"):
        build_model(bad, "bad.toml")
    bad = copy.deepcopy(d)
    bad["lengths"][0]["default_m"] = 5.0
    with pytest.raises(ModelError, match="default outside"):
        build_model(bad, "bad.toml")


def test_bench_biomod_is_the_same_model(model, tmp_path):
    """The bench's bioMod of the human model (biorbd side-by-side) puts its markers where
    pinocchio puts the joint centres, at a random pose (biorbd is an independent library)."""
    biorbd = pytest.importorskip("biorbd")
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "run_bench", Path(__file__).resolve().parents[2] / "bench" / "run_bench.py")
    rb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rb)
    path = tmp_path / "human.bioMod"
    path.write_text(rb.biomod_text(model))
    bm = biorbd.Model(str(path))
    assert bm.nbQ() == model.pin_model.nq and bm.nbMarkers() == len(model.point_names)
    x = _pose(model, np.random.default_rng(5))
    kin = model.kinematics()
    q = kin.q_of(x)
    got = np.array([m.to_array() for m in bm.markers(q)])
    np.testing.assert_allclose(got, kin.positions(x), atol=1e-9)


def test_fast_positions_and_gathered_jacobian_equal_pinocchio(model):
    """evaluate() reads the points from the prismatic joints' world axes and builds H by a
    signed gather (no per-joint Python loop): equal to pinocchio's own placements ``oMi`` and
    to the masked product with M, on the full and on the active evaluator."""
    import pinocchio as pin

    rng = np.random.default_rng(11)
    for act in (None, model.observable):
        kin = type(model.kinematics())(model, act)
        assert kin._fast_positions and kin._gather
        slow = type(model.kinematics())(model, act)
        slow._fast_positions = False
        slow._gather = False
        for _ in range(5):
            x = _pose(model, rng)
            xa = x if act is None else x[act]
            h, H = (a.copy() for a in kin.evaluate(xa))
            pin.forwardKinematics(model.pin_model, kin._data, kin.q_of(xa))
            oMi = np.array([kin._data.oMi[i].translation for i in model.point_joints])
            np.testing.assert_allclose(h, oMi.ravel(), atol=1e-13)
            np.testing.assert_allclose(kin.positions(xa), oMi, atol=1e-13)
            h2, H2 = slow.evaluate(xa)
            np.testing.assert_allclose(h2, h, atol=1e-13)
            np.testing.assert_allclose(H2, H, atol=1e-13)
            np.testing.assert_allclose(slow.positions(xa), oMi, atol=1e-13)


SIDED = ("upper_arm", "forearm", "shank", "foot", "pelvis_half_width")


def test_side_lengths_split_a_pair_into_its_two_sides(model):
    """``load_model(side_lengths=...)``: each named pair becomes ``<name>_r`` / ``<name>_l``,
    one state each; the bone between the side's two joint centres (measured on the points,
    not read back from the state) has the side's own length; with both sides equal the
    points are the paired model's."""
    sided = load_model(side_lengths=SIDED)
    assert sided.n_state == model.n_state + len(SIDED)
    for n in SIDED:
        assert {n + "_r", n + "_l"} <= set(sided.length_names)
        assert n not in sided.length_names
    rng = np.random.default_rng(21)
    x = _pose(model, rng)
    xs = sided.default_x.copy()
    for i, name in enumerate(sided.state_names):
        stem = name[:-2] if name[:-2] in SIDED else name
        xs[i] = x[model.index(stem)]
    np.testing.assert_allclose(sided.kinematics().positions(xs),
                               model.kinematics().positions(x), atol=1e-12)
    pts = sided.point_names
    bones = {"upper_arm": ("shoulder", "elbow"), "forearm": ("elbow", "wrist"),
             "shank": ("knee", "ankle"), "foot": ("ankle", "foot")}
    xs[sided.index("forearm_r")], xs[sided.index("forearm_l")] = 0.27, 0.22
    xs[sided.index("shank_r")], xs[sided.index("shank_l")] = 0.45, 0.40
    p = sided.kinematics().positions(xs)
    for n, (a, b) in bones.items():
        for s in ("_r", "_l"):
            d = np.linalg.norm(p[pts.index(b + s)] - p[pts.index(a + s)])
            assert d == pytest.approx(xs[sided.index(n + s)], abs=1e-12)
    # the Jacobian of the split lengths is exact too
    kin = sided.kinematics()
    _, H = (a.copy() for a in kin.evaluate(xs))
    eps = 1e-6
    for n in ("forearm_r", "forearm_l", "pelvis_half_width_l"):
        d = np.zeros(sided.n_state)
        d[sided.index(n)] = eps
        fd = (kin.evaluate(xs + d)[0].copy() - kin.evaluate(xs - d)[0].copy()) / (2 * eps)
        np.testing.assert_allclose(H[:, sided.index(n)], fd, atol=1e-7)


def test_side_lengths_errors():
    with pytest.raises(ModelError, match="unknown length.*toe"):
        load_model(side_lengths=("toe",))
    with pytest.raises(ModelError, match="'head' does not drive one right"):
        load_model(side_lengths=("head",))
    with pytest.raises(ModelError, match="listed twice"):
        load_model(side_lengths=("foot", "foot"))
