"""The human kinematic model of the fusion filter, built with Pinocchio (the only module that
imports it).

The model (paper §2.2) is a data table, ``protocols/models/colombel2020_human.toml``: a root
translation (3 prismatic joints), 31 revolute joint angles and 12 segment lengths, each length
a prismatic joint along its segment (one per side for the left/right symmetric ones). The
filter state is

    x = [root (3), angles (31), lengths (12)]        (46,)

and the Pinocchio configuration is ``q = M x`` with a constant matrix ``M`` of 0/±1 entries
(signs make the angles anatomical and side-independent; a symmetric length drives two joints).
The measurement model ``h(x)`` is the 18 joint-centre points (each the origin of the prismatic
joint that ends its segment), flattened to 54 values, and ``H = dh/dx = J_q M`` exactly, with
``J_q`` from :func:`pinocchio.computeJointJacobians`.

Per-run mutable state (work buffers) lives in :class:`Kinematics`, so one :class:`HumanModel`
can serve many runs; the ``pinocchio.Data`` is shared by the evaluators of a model within a thread
(each call recomputes what it reads).
"""

from __future__ import annotations

import math
import threading
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from kinect_eval.errors import ModelError
from kinect_eval.fusion import kernels

__all__ = ["DofRow", "HumanModel", "Kinematics", "build_model", "inverse_kinematics",
           "split_side_lengths"]

_AXES = {"x": 0, "y": 1, "z": 2}
_REVOLUTE = (pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)
_PRISMATIC = (pin.JointModelPX, pin.JointModelPY, pin.JointModelPZ)


@dataclass(frozen=True)
class DofRow:
    """One row of the model's degree-of-freedom table (for documentation and reports)."""

    state: str
    kind: str  # "root" | "angle" | "length"
    joints: tuple[str, ...]  # pinocchio joint(s) it drives
    axis: str  # e.g. "+z" in the parent frame
    lower: float  # rad or m (after the margin, as used by the filter)
    upper: float
    note: str = ""


@dataclass(frozen=True, eq=False)
class HumanModel:
    """A human model ready for the filter (immutable; create a :class:`Kinematics` per run).

    Attributes
    ----------
    name, source : model name and the file read.
    state_names : ``(n,)`` names of x, n = n_root + n_angles + n_lengths (46 by default).
    point_names : the joint-centre points, in the order of ``h(x)`` (18).
    lower, upper : ``(n,)`` bounds of x (rad / m); ±inf where unbounded.
    default_x : ``(n,)`` standing anatomical pose at the origin with the default lengths.
    M : ``(nq, n)`` constant map ``q = M x``.
    pin_model : the :class:`pinocchio.Model`.
    point_joints : pinocchio joint id of each point.
    support : ``(n_points, nv)`` bool, joint velocity k moves point j.
    dof_table : one :class:`DofRow` per state variable.
    length_segments : length name -> the segment it measures (text).
    observable : ``(n,)`` bool; False for a state the points cannot see (the filter freezes it).
    """

    name: str
    source: str
    state_names: tuple[str, ...]
    n_root: int
    n_angles: int
    n_lengths: int
    point_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    default_x: np.ndarray
    M: np.ndarray
    pin_model: Any
    point_joints: tuple[int, ...]
    support: np.ndarray
    dof_table: tuple[DofRow, ...]
    length_segments: Mapping[str, str]
    observable: np.ndarray

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    @property
    def angle_slice(self) -> slice:
        return slice(self.n_root, self.n_root + self.n_angles)

    @property
    def length_slice(self) -> slice:
        return slice(self.n_root + self.n_angles, self.n_state)

    @property
    def length_names(self) -> tuple[str, ...]:
        return self.state_names[self.length_slice]

    @property
    def angle_names(self) -> tuple[str, ...]:
        return self.state_names[self.angle_slice]

    def index(self, state_name: str) -> int:
        return self.state_names.index(state_name)

    def kinematics(self) -> Kinematics:
        """A fresh evaluator of the full state (own buffers, pinocchio.Data shared per thread)."""
        return Kinematics(self)


def _fail(source: str, what: str) -> ModelError:
    return ModelError(f"{source}: {what}")


def split_side_lengths(d: Mapping[str, Any], names: Sequence[str],
                       source: str = "<memory>") -> dict[str, Any]:
    """A copy of the model table ``d`` in which each symmetric length of ``names`` (one that
    drives a right and a left joint, ``*_r`` and ``*_l``) becomes two lengths,
    ``<name>_r`` and ``<name>_l``, each driving its own side's joint with the same default
    and limits: the state grows by one entry per name. The shipped model has the paper's
    one length per left/right pair (``[fusion] side_lengths``, docs/fusion.md).
    """
    want = list(dict.fromkeys(str(n) for n in names))
    if len(want) != len(names):
        raise _fail(source, "side_lengths: a length is listed twice")
    try:
        lengths = [dict(ln) for ln in d["lengths"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise _fail(source, f"missing or bad top-level entry: {exc}") from None
    by_name = {str(ln.get("name")): ln for ln in lengths}
    unknown = [n for n in want if n not in by_name]
    if unknown:
        raise _fail(source, f"side_lengths: unknown length(s) {', '.join(unknown)} "
                            f"(known: {', '.join(by_name)})")
    out: list[dict[str, Any]] = []
    for ln in lengths:
        name = str(ln["name"])
        if name not in want:
            out.append(ln)
            continue
        joints = list(ln.get("joints", []))
        sides = sorted(str(j.get("joint", ""))[-2:] for j in joints)
        if sides != ["_l", "_r"]:
            raise _fail(source, f"side_lengths: length {name!r} does not drive one right "
                                f"(*_r) and one left (*_l) joint, so it has no sides")
        for side in ("_r", "_l"):
            j = next(j for j in joints if str(j["joint"]).endswith(side))
            seg = str(ln.get("segment", name))
            out.append({**ln, "name": name + side, "joints": [dict(j)],
                        "segment": f"{seg} ({'right' if side == '_r' else 'left'})"})
    return {**dict(d), "lengths": out}


def _read_tables(
    d: Mapping[str, Any], source: str
) -> tuple[float, list[Any], list[Any], list[Any], dict[str, Any]]:
    """The margin (rad) and the root, angle, length and point tables of a model table."""
    try:
        margin = math.radians(float(d.get("limit_margin_deg", 0.0)))
        roots = list(d["root"])
        angles = list(d["angles"])
        lengths = list(d["lengths"])
        points = dict(d["points"])
    except (KeyError, TypeError, ValueError) as exc:
        raise _fail(source, f"missing or bad top-level entry: {exc}") from None
    return margin, roots, angles, lengths, points


def _pending_joints(angles: Sequence[Any], lengths: Sequence[Any]
                    ) -> list[tuple[str, dict[str, Any]]]:
    """The angle and length joints to create, as ``(kind, entry)``: angles and lengths may
    refer to each other as parents, so :meth:`_ModelBuilder.attach_joints` creates them in
    dependency order (a length joint's entry carries its length's name as ``_length``)."""
    pending: list[tuple[str, dict[str, Any]]] = []
    for a in angles:
        pending.append(("angle", dict(a)))
    for ln in lengths:
        for j in ln.get("joints", []):
            pending.append(("length", {**dict(j), "_length": ln["name"]}))
    return pending


class _ModelBuilder:
    """The pinocchio model and the state table :func:`build_model` fills in, in order: the
    root translation, the angle and length states, their joints, the length rows."""

    def __init__(self, name: str, source: str) -> None:
        self.source = source
        self.model = pin.Model()
        self.model.name = name
        self.joint_id: dict[str, int] = {}
        # each pinocchio joint (in creation order) -> (state index, sign)
        self.drives: list[tuple[int, float]] = []
        self.state_names: list[str] = []
        self.lower: list[float] = []
        self.upper: list[float] = []
        self.rows: list[DofRow] = []
        self.default_x: list[float] = []
        self.observable: list[bool] = []

    def add(self, name: str, parent: str, jm: Any, state: int, sign: float) -> None:
        """Create pinocchio joint ``name`` under ``parent``, driven by ``sign * x[state]``."""
        if name in self.joint_id:
            raise _fail(self.source, f"joint {name!r} defined twice")
        if parent not in self.joint_id:
            raise _fail(self.source,
                        f"joint {name!r}: parent {parent!r} is not defined before it")
        self.joint_id[name] = self.model.addJoint(self.joint_id[parent], jm,
                                                  pin.SE3.Identity(), name)
        self.drives.append((state, sign))

    def axis_of(self, entry: Mapping[str, Any], what: str) -> int:
        ax = entry.get("axis")
        if ax not in _AXES:
            raise _fail(self.source, f"{what}: axis must be x, y or z, got {ax!r}")
        return _AXES[ax]

    def add_state(self, name: str, lower: float, upper: float, default: float,
                  observable: bool) -> None:
        self.state_names.append(name)
        self.lower.append(lower)
        self.upper.append(upper)
        self.default_x.append(default)
        self.observable.append(observable)

    def add_roots(self, roots: Sequence[Any]) -> int:
        """The root translation: one prismatic joint and state per entry, chained; returns
        their number. The last of them is the joint ``"root"``."""
        self.joint_id["universe"] = 0
        parent = "universe"
        for r in roots:
            name = str(r["name"])
            ax = self.axis_of(r, name)
            idx = len(self.state_names)
            self.add_state(name, float(r["lower_m"]), float(r["upper_m"]), 0.0, True)
            self.add(name, parent, _PRISMATIC[ax](), idx, 1.0)
            self.rows.append(DofRow(name, "root", (name,), f"+{r['axis']}", self.lower[-1],
                                    self.upper[-1], "working-frame translation of the spine base"))
            parent = name
        if not roots:
            raise _fail(self.source, "no root translation")
        self.joint_id["root"] = self.joint_id[parent]
        return len(self.state_names)

    def add_angle_states(self, angles: Sequence[Any], margin: float) -> None:
        """One state per angle, its limits widened by ``margin`` (rad) when physiological."""
        for a in angles:
            name = str(a["name"])
            phys = bool(a.get("physiological", True))
            m = margin if phys else 0.0
            lo = math.radians(float(a["lower_deg"])) - m
            hi = math.radians(float(a["upper_deg"])) + m
            if not lo < hi:
                raise _fail(self.source,
                            f"angle {name!r}: lower limit is not below the upper one")
            self.add_state(name, lo, hi, 0.0, bool(a.get("observable", True)))

    def add_length_states(self, lengths: Sequence[Any]) -> None:
        """One state per length, starting at its default."""
        for ln in lengths:
            name = str(ln["name"])
            lo, hi, df = float(ln["lower_m"]), float(ln["upper_m"]), float(ln["default_m"])
            if not lo <= df <= hi:
                raise _fail(self.source, f"length {name!r}: default outside its limits")
            self.add_state(name, lo, hi, df, True)

    def attach_joints(self, pending: list[tuple[str, dict[str, Any]]],
                      angle_index: Mapping[str, int], length_index: Mapping[str, int],
                      lengths: Sequence[Any]) -> dict[str, list[str]]:
        """Create the joints of ``pending`` (:func:`_pending_joints`), each once its parent
        exists (an angle's with its :class:`DofRow`); returns length name -> its joints."""
        length_joints: dict[str, list[str]] = {str(ln["name"]): [] for ln in lengths}
        progress = True
        while pending and progress:
            progress = False
            rest = []
            for kind, e in pending:
                name = str(e["joint"] if kind == "length" else e["name"])
                par = str(e.get("parent", ""))
                if par not in self.joint_id:
                    rest.append((kind, e))
                    continue
                ax = self.axis_of(e, name)
                sign = float(e.get("sign", 1))
                if sign not in (1.0, -1.0):
                    raise _fail(self.source, f"joint {name!r}: sign must be 1 or -1")
                if kind == "angle":
                    self.add(name, par, _REVOLUTE[ax](), angle_index[name], sign)
                    i = angle_index[name]
                    row = DofRow(name, "angle", (name,),
                                 f"{'+' if sign > 0 else '-'}{e['axis']}",
                                 self.lower[i], self.upper[i], _angle_note(e))
                    self.rows.append(row)
                else:
                    self.add(name, par, _PRISMATIC[ax](), length_index[e["_length"]], sign)
                    length_joints[e["_length"]].append(name)
                progress = True
            pending = rest
        if pending:
            names = [str(e.get("joint", e.get("name"))) for _, e in pending]
            raise _fail(self.source,
                        f"joints with an undefined parent: {', '.join(names)}")
        return length_joints

    def add_length_rows(self, lengths: Sequence[Any], length_joints: Mapping[str, list[str]],
                        length_index: Mapping[str, int]) -> None:
        """One :class:`DofRow` per length (which must drive a joint)."""
        for ln in lengths:
            name = str(ln["name"])
            if not length_joints[name]:
                raise _fail(self.source, f"length {name!r} drives no joint")
            i = length_index[name]
            self.rows.append(DofRow(name, "length", tuple(length_joints[name]),
                                    str(ln.get("segment", "")), self.lower[i], self.upper[i],
                                    f"default {float(ln['default_m']):.3f} m"))

    def drive_matrix(self) -> np.ndarray:
        """``M`` ``(nq, n)``: ``q = M x`` (only 1-DoF joints)."""
        model = self.model
        nq, n = model.nq, len(self.state_names)
        if nq != len(self.drives) or model.nv != nq:
            raise _fail(self.source, "only 1-DoF joints are supported")
        M = np.zeros((nq, n))
        for k, (state, sign) in enumerate(self.drives):  # joint k+1 has q index k
            M[model.joints[k + 1].idx_q, state] = sign
        return M

    def point_support(self, points: Mapping[str, Any]
                      ) -> tuple[tuple[str, ...], tuple[int, ...], np.ndarray]:
        """The point names, the joint of each and ``support`` ``(n_points, nv)`` bool
        (joint velocity k moves point j)."""
        model = self.model
        point_names = tuple(points)
        try:
            point_joints = tuple(self.joint_id[str(points[p])] for p in point_names)
        except KeyError as exc:
            raise _fail(self.source, f"point refers to an unknown joint {exc}") from None
        support = np.zeros((len(point_names), model.nv), dtype=bool)
        for j, jid in enumerate(point_joints):
            for s in model.supports[jid]:
                if s > 0:
                    support[j, model.joints[s].idx_v] = True
        return point_names, point_joints, support


def build_model(d: Mapping[str, Any], source: str = "<memory>") -> HumanModel:
    """Build a :class:`HumanModel` from a parsed model table (see the shipped TOML)."""
    margin, roots, angles, lengths, points = _read_tables(d, source)
    b = _ModelBuilder(str(d.get("name", "human")), source)
    n_root = b.add_roots(roots)
    pending = _pending_joints(angles, lengths)
    angle_index = {str(a["name"]): n_root + i for i, a in enumerate(angles)}
    length_index = {
        str(ln["name"]): n_root + len(angles) + i for i, ln in enumerate(lengths)
    }
    b.add_angle_states(angles, margin)
    b.add_length_states(lengths)
    state_names = b.state_names
    if len(set(state_names)) != len(state_names):
        raise _fail(source, "state names are not unique")
    length_joints = b.attach_joints(pending, angle_index, length_index, lengths)
    b.add_length_rows(lengths, length_joints, length_index)
    M = b.drive_matrix()
    point_names, point_joints, support = b.point_support(points)
    order = {name: i for i, name in enumerate(state_names)}
    rows = sorted(b.rows, key=lambda r: order[r.state])
    segs = {str(ln["name"]): str(ln.get("segment", "")) for ln in lengths}
    return HumanModel(
        name=b.model.name, source=source, state_names=tuple(state_names), n_root=n_root,
        n_angles=len(angles), n_lengths=len(lengths), point_names=point_names,
        lower=np.array(b.lower), upper=np.array(b.upper), default_x=np.array(b.default_x),
        M=M, pin_model=b.model, point_joints=point_joints, support=support,
        dof_table=tuple(rows), length_segments=segs,
        observable=np.array(b.observable, dtype=bool),
    )


def _angle_note(e: Mapping[str, Any]) -> str:
    notes = []
    if not e.get("physiological", True):
        notes.append("not physiological")
    if not e.get("observable", True):
        notes.append("not observable, frozen at 0")
    return "; ".join(notes)


_local = threading.local()


def _shared_data(model: HumanModel) -> Any:
    """The ``pinocchio.Data`` of ``model`` for this thread, shared by its evaluators: every
    :class:`Kinematics` call recomputes what it then reads, so sharing within a thread is safe,
    and creating a ``Data`` of this model costs 10-50 ms (twice per :func:`fuse`)."""
    cache = getattr(_local, "data", None)
    if cache is None:
        cache = _local.data = weakref.WeakKeyDictionary()
    d = cache.get(model)
    if d is None:
        d = cache[model] = model.pin_model.createData()
    return d


class Kinematics:
    """Forward kinematics and the measurement Jacobian of one run (own work buffers).

    ``evaluate(x)`` returns ``h`` ``(3*n_points,)`` metres and ``H`` ``(3*n_points, n)``; the
    arrays are work buffers, overwritten by the next call (copy them to keep them).
    """

    def __init__(self, model: HumanModel, active: np.ndarray | None = None) -> None:
        """``active``: ``(n,)`` bool, the state variables this evaluator takes (default all);
        the others stay at the model's ``default_x`` (``x`` passed in is the active part)."""
        self.model = model
        act = np.ones(model.n_state, bool) if active is None else np.asarray(active, bool)
        self.active = act
        pm = self._pm = model.pin_model
        self._data = _shared_data(model)
        self._ids = list(model.point_joints)
        npt = len(self._ids)
        nv = pm.nv
        self._M = np.ascontiguousarray(model.M[:, act])
        self._q0 = model.M[:, ~act] @ model.default_x[~act]
        support = np.asarray(model.support, bool)  # (npt, nv)
        # Positions without a Python loop over pinocchio's SE3 objects: every joint placement
        # is the identity (build_model), so a revolute joint does not move its origin and a
        # prismatic joint i moves it by q_i along its world axis, which is its column of the
        # WORLD Jacobian (linear part; the angular part is 0). A point, the origin of its
        # joint, is therefore p_j = sum_i support[j, i] prismatic[i] q_i J_lin[:, i].
        prismatic = np.zeros(nv, bool)
        joints = pm.joints  # (a copy: read once)
        for jid in range(1, pm.njoints):
            jm = joints[jid]
            if jm.shortname() in ("JointModelPX", "JointModelPY", "JointModelPZ"):
                prismatic[jm.idx_v] = True
        identity = all(np.array_equal(pl.homogeneous, np.eye(4)) for pl in pm.jointPlacements)
        self._fast_positions = identity
        self._pmask = (support & prismatic[None, :]).astype(float)  # (npt, nv)
        # H = (J_lin - skew(p) J_ang) masked by the support, times M. M has 0/+-1 entries and
        # a point's support meets each column of M in at most one joint (a symmetric length
        # drives one joint per side), so the product is a gather with a sign:
        # H[r, s] = sign[r, s] * Hq[r, col[r, s]] (sign 0 where the point does not depend on s).
        Ma = self._M  # (nq, n_active); nq == nv, q index == v index (1-DoF joints)
        contrib = support[:, :, None] & (Ma[None, :, :] != 0)  # (npt, nv, n_active)
        self._gather = bool(contrib.sum(axis=1).max(initial=0) <= 1)
        col = np.argmax(contrib, axis=1)  # (npt, n_active)
        sign = np.where(contrib.any(axis=1), Ma[col, np.arange(Ma.shape[1])[None, :]], 0.0)
        rows3 = np.arange(3 * npt)[:, None]
        self._flat = np.ascontiguousarray(rows3 * nv + np.repeat(col, 3, axis=0))
        self._col = np.ascontiguousarray(np.repeat(col, 3, axis=0), dtype=np.int64)
        self._sign = np.ascontiguousarray(np.repeat(sign, 3, axis=0))
        self._mask = np.repeat(support, 3, axis=0).astype(float)  # (3 npt, nv)
        # Hq = A J with A (3 npt, 6) = [I_3, -skew(p_j)] per point; A (flattened) is linear in
        # [h, 1]: A = T [h, 1], T holding the identity blocks and the signs of the skew parts.
        T = np.zeros((3 * npt, 6, 3 * npt + 1))
        for j in range(npt):
            for a in range(3):
                T[3 * j + a, a, -1] = 1.0
            # -skew(p) = [[0, pz, -py], [-pz, 0, px], [py, -px, 0]]
            for a, b, c, sg in ((0, 1, 2, 1.0), (0, 2, 1, -1.0), (1, 0, 2, -1.0),
                                (1, 2, 0, 1.0), (2, 0, 1, 1.0), (2, 1, 0, -1.0)):
                T[3 * j + a, 3 + b, 3 * j + c] = sg
        self._T = np.ascontiguousarray(T.reshape(3 * npt * 6, 3 * npt + 1))
        self._A = np.zeros((3 * npt, 6))
        self._haug = np.zeros(3 * npt + 1)
        self._haug[-1] = 1.0
        self._h = self._haug[: 3 * npt]  # a view: h is the leading part of [h, 1]
        self._q = np.zeros(pm.nq)
        self._pq = np.zeros((npt, nv))
        self._Hq = np.zeros((3 * npt, nv))
        self._H = np.zeros((3 * npt, int(act.sum())))

    def q_of(self, x: np.ndarray) -> np.ndarray:
        """Pinocchio configuration ``(nq,)`` of a state ``(n,)``."""
        return self._M @ x + self._q0

    def _points(self, J: np.ndarray, q: np.ndarray) -> np.ndarray:
        """``(n_points, 3)`` positions after :func:`pinocchio.computeJointJacobians` (new)."""
        if self._fast_positions:
            return (self._pmask * q) @ J[:3].T
        oMi = self._data.oMi
        return np.array([oMi[i].translation for i in self._ids])

    def positions(self, x: np.ndarray) -> np.ndarray:
        """``(n_points, 3)`` joint-centre positions of state ``x`` (new array)."""
        q = self._M @ x + self._q0
        if self._fast_positions:
            return self._points(pin.computeJointJacobians(self._pm, self._data, q), q)
        pin.forwardKinematics(self._pm, self._data, q)
        oMi = self._data.oMi
        return np.array([oMi[i].translation for i in self._ids])

    def positions_batch(self, xs: np.ndarray) -> np.ndarray:
        """``(N, n_points, 3)`` joint-centre positions of the states ``xs`` ``(N, n)`` (new
        array; one pinocchio call per state)."""
        xs = np.asarray(xs, dtype=float)
        if not self._fast_positions:
            return np.stack([self.positions(x) for x in xs]) if len(xs) else np.zeros(
                (0, self._pmask.shape[0], 3))
        qs = xs @ self._M.T + self._q0
        out = np.empty((len(xs), self._pmask.shape[0], 3))
        for k in range(len(xs)):
            J = pin.computeJointJacobians(self._pm, self._data, qs[k])
            kernels.point_positions(J, qs[k], self._pmask, out[k])
        return out

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``h(x)`` ``(3*n_points,)`` and ``H = dh/dx`` ``(3*n_points, n)`` (work buffers)."""
        q = np.matmul(self._M, x, out=self._q)
        q += self._q0
        J = pin.computeJointJacobians(self._pm, self._data, q)  # (6, nv), WORLD
        h = self._h
        if self._fast_positions and self._gather:  # compiled: one call for h and H
            kernels.point_jacobian(J, q, self._pmask, self._col, self._sign, h, self._H)
            return h, self._H
        if self._fast_positions:
            np.matmul(np.multiply(self._pmask, q, out=self._pq), J[:3].T,
                      out=h.reshape(-1, 3))
        else:
            h[:] = self._points(J, q).reshape(-1)
        # point velocity = v_origin + w x p = J_lin - skew(p) J_ang = A J (for the columns
        # in the point's support)
        A = self._A
        np.matmul(self._T, self._haug, out=A.reshape(-1))
        Hq = np.matmul(A, J, out=self._Hq)
        if self._gather:
            np.multiply(Hq.take(self._flat), self._sign, out=self._H)
        else:
            Hq *= self._mask
            np.matmul(Hq, self._M, out=self._H)
        return h, self._H

    def jacobian_local_world_aligned(self, x: np.ndarray) -> np.ndarray:
        """``H`` from :func:`pinocchio.getJointJacobian` (LOCAL_WORLD_ALIGNED, rows 0:3), one
        point at a time: the slow reference :meth:`evaluate` is tested against."""
        pin.computeJointJacobians(self._pm, self._data, self._M @ x + self._q0)
        lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        blocks = [pin.getJointJacobian(self._pm, self._data, i, lwa)[:3] for i in self._ids]
        return np.vstack(blocks) @ self._M


def inverse_kinematics(
    kin: Kinematics,
    target_m: np.ndarray,
    x0: np.ndarray,
    *,
    weights: np.ndarray | None = None,
    free: Sequence[bool] | np.ndarray | None = None,
    iterations: int = 100,
    tol: float = 1e-10,
) -> tuple[np.ndarray, float]:
    """Weighted least-squares inverse kinematics (Levenberg-Marquardt, pinocchio Jacobian).

    Parameters
    ----------
    target_m : ``(n_points, 3)`` target joint centres; NaN points are ignored.
    x0 : ``(n,)`` start state; variables with ``free`` False stay at their value.
    weights : ``(n_points,)`` non-negative point weights (default 1).
    Returns the state (clamped into the model's limits) and the RMS point error (m).
    """
    model = kin.model
    z = np.asarray(target_m, dtype=float).reshape(-1)
    w = np.ones(len(model.point_names)) if weights is None else np.asarray(weights, float)
    w3 = np.repeat(w, 3)
    ok = np.isfinite(z) & (w3 > 0)
    if not ok.any():
        raise ModelError("inverse kinematics: no finite target point")
    zf = np.where(ok, z, 0.0)
    w3 = np.where(ok, w3, 0.0)
    fmask = np.ones(model.n_state, bool) if free is None else np.asarray(free, bool)
    x = np.clip(np.asarray(x0, float).copy(), model.lower, model.upper)

    def cost(xv: np.ndarray) -> float:
        h, _ = kin.evaluate(xv)
        return float(np.sum(w3 * (zf - h) ** 2))

    c = cost(x)
    lam = 1e-3
    for _ in range(iterations):
        h, H = kin.evaluate(x)
        r = w3 * (zf - h)
        J = H[:, fmask]
        A = J.T @ (w3[:, None] * J)
        g = J.T @ r
        dg = np.diag(A).copy()
        improved = False
        for _ in range(12):
            step = np.linalg.solve(A + lam * np.diag(dg + 1e-9), g)
            xn = x.copy()
            xn[fmask] += step
            xn = np.clip(xn, model.lower, model.upper)
            cn = cost(xn)
            if cn < c:
                improved = True
                lam = max(lam / 3.0, 1e-9)
                break
            lam *= 4.0
        if not improved:
            break
        dc = c - cn
        x, c = xn, cn
        if dc < tol * max(c, 1e-12) or c < 1e-18:
            break
    rms = math.sqrt(c / max(float(np.sum(w3)), 1e-12)) if np.sum(w3) > 0 else float("nan")
    return x, rms
