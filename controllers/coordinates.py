"""Paper coordinates q = Q(theta) [MB08, §3] and the dynamics expressed in them.

The first m coordinates are the wall gaps, so that Φ = {q | D q >= 0} with D = [I_m 0];
the others complete them into a local diffeomorphism:

* position part (2 coordinates): ``q_pos = R p(theta) - c`` with the rows of R the unit
  normals of the walls (m = 2: the corner), or normal and tangent (m = 1: gap and
  position along the wall), or the identity (m = 0: Cartesian x, y);
* for n >= 3: the end-effector orientation ``phi = theta_1 + ... + theta_n``;
* for n >= 4: the first n - 3 joint angles.

With ``dq = Jq(theta) dtheta`` the dynamics in q are ([MB08, (11)], McClamroch & Wang):
``M_q = Jq^{-T} M Jq^{-1}``, ``C_q = Jq^{-T} (C - M Jq^{-1} dJq) Jq^{-1}``,
``G_q = Jq^{-T} G`` and ``T(q) = Jq^{-T}`` (``T(q) U`` is the generalised force in q);
``dM_q/dt - 2 C_q`` stays skew-symmetric. The controller never forms M_q: a law written in q
maps to joint torques ``U = M a_r + C v_r + G + Jq^T F`` with ``v_r = Jq^{-1} dq_r``,
``a_r = Jq^{-1} (ddq_r - dJq v_r)``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from sim.config import ArmConfig, Wall
from sim.errors import ConfigError, as_finite_vector
from sim.model import KIND_ARM, Model, jacobian_dot, point_jacobian_dot
from sim.jit import callee, inlined

#: |det R| below this means the wall normals are (nearly) parallel.
DEPENDENT_TOL = 1e-6


def coordinate_frame(walls) -> tuple[np.ndarray, np.ndarray]:
    """``(R (2, 2), c (2,))`` of the position part ``q_pos = R p - c`` for 0, 1 or 2 walls."""
    walls = tuple(walls)
    m = len(walls)
    R = np.eye(2)
    c = np.zeros(2)
    if m == 1:
        nx, ny = walls[0].normal
        R = np.array([[nx, ny], [ny, -nx]])
        c = np.array([walls[0].offset, 0.0])
    elif m == 2:
        R = np.array([walls[0].normal, walls[1].normal], dtype=float)
        c = np.array([walls[0].offset, walls[1].offset])
        det = float(np.linalg.det(R))
        if abs(det) < DEPENDENT_TOL:
            raise ConfigError(
                f"the wall normals {walls[0].normal} and {walls[1].normal} are dependent "
                f"(|det| = {abs(det):.2e} < {DEPENDENT_TOL}): the gaps cannot both be paper "
                f"coordinates [MB08, §3, footnote 1]. Use walls that meet at a corner."
            )
    elif m > 2:
        raise ConfigError(
            f"the controller handles at most 2 walls on a planar end effector, got {m}: "
            f"more than two wall normals in the plane are linearly dependent [MB08, §3, "
            f"footnote 1]. Simulate extra walls with sim.Simulator, but keep at most two for "
            f"the controller's task."
        )
    return R, c


#: Columns of a coordinate row (:func:`coordinate_rows`): the row's unit vector (a_x,
#: a_y), the point's link (0-based; -1: the orientation phi, -2 - k: the joint angle
#: theta_k), the point's fraction s of that link, and its distance ``d_back`` back from the
#: tip along the last link (0 for the tip; what :func:`controllers.reference.reference_q`
#: needs to place the point's reference).
#: ``R[0, ROW_GENERAL]`` is 1 when a row acts on another point than the tip (else 0: the
#: kernels then run the straight-line code of the tip-only coordinates, as before issue 32).
ROW_AX, ROW_AY, ROW_LINK, ROW_S, ROW_BACK, ROW_GENERAL = range(6)
N_ROW = 6


def wall_point(wall: Wall, n: int):
    """``(link, s)`` of the single point of a controller wall, resolved on an arm of ``n``
    links; the elbow (end of link n-2) is the start of the last link, written ``(n - 2,
    1.0)`` as :class:`sim.ContactPoint` resolves it."""
    pt = wall.points[0]
    return pt.resolve(n), float(pt.s)


def split_points(walls, n: int) -> tuple[Wall, ...]:
    """The controller's walls with one point each: a wall that lists several points (a
    floor under the tip and the elbow) becomes one wall per point, named
    ``"<wall>@<point>"`` (``"floor@elbow"``, as :attr:`sim.Simulator.labels`), in the order of
    :func:`sim.config.constraints_of`, so that the controller's wall i is the plant's
    constraint row i (its gap, its multiplier, its phase). A plant built from these walls
    has exactly the constraints of the walls given: the same gaps, in the same order."""
    from dataclasses import replace

    out = []
    for w in walls:
        if not isinstance(w, Wall):
            out.append(w)  # reported by the checks
            continue
        if len(w.points) == 1:
            out.append(w)
            continue
        for pt in w.points:
            out.append(replace(w, points=(pt,), name=f"{w.name or 'wall'}@{pt.name}"))
    return tuple(out)


def coordinate_rows(arm: ArmConfig, walls) -> tuple[np.ndarray, np.ndarray]:
    """The coordinate rows ``(R (n, N_ROW), c (n,))`` of ``q = Q(theta)`` [MB08, §3] for
    walls with one point each (:func:`split_points`).

    * first the m gaps, ``q_i = n_i . p_i(theta) - offset_i`` for wall i and its point
      p_i, so that ``Phi = {q | D q >= 0}`` with ``D = [I_m 0]`` [MB08, §3];
    * then the end effector's position where no gap fixes it: along the single wall on
      the tip (the tangent ``(n_y, -n_x)``), or both Cartesian coordinates if no wall
      acts on the tip, none with two (the corner);
    * then, up to n rows, the orientation phi (unless a wall acts on another point of
      the last link: its gap and the tip's coordinates fix phi) and the joint angles
      theta_0, theta_1, ...

    With every wall on the tip these are the rows of :func:`coordinate_frame` followed by
    phi and theta_0, ...: the coordinates of the controller before issue 32. Raises
    :class:`ConfigError` for more rows than n (the gaps cannot all be coordinates)."""
    walls = tuple(walls)
    n = arm.n
    rows, offs = [], []
    tip_walls = []
    non_tip = False
    for w in walls:
        link, s = wall_point(w, n)
        tip = link == n - 1 and s == 1.0
        back = 0.0 if tip else (arm.lengths[n - 1] if link == n - 2 and s == 1.0
                                else (1.0 - s) * arm.lengths[n - 1])
        rows.append([w.normal[0], w.normal[1], float(link), s, back])
        offs.append(float(w.offset))
        if tip:
            tip_walls.append(w)
        else:
            non_tip = True
    if not non_tip:
        R, c = coordinate_frame(walls)
        rows = [[R[i, 0], R[i, 1], float(n - 1), 1.0, 0.0] for i in range(2)]
        offs = [float(c[0]), float(c[1])]
    elif len(tip_walls) == 1:
        nx, ny = tip_walls[0].normal
        rows.append([ny, -nx, float(n - 1), 1.0, 0.0])
        offs.append(0.0)
    elif not tip_walls:
        rows += [[1.0, 0.0, float(n - 1), 1.0, 0.0], [0.0, 1.0, float(n - 1), 1.0, 0.0]]
        offs += [0.0, 0.0]
    if len(rows) > n:
        raise ConfigError(
            f"the walls give {len(rows)} paper coordinates (the {len(walls)} gaps and the "
            f"end effector's free position), more than the arm's n = {n} joints: the gaps "
            f"cannot all be independent coordinates [MB08, §3]. Use fewer walls or points, "
            f"or a longer arm.")
    extra = [] if non_tip else [-1.0]
    extra += [-2.0 - k for k in range(n)]
    k = 0
    while len(rows) < n:
        rows.append([0.0, 0.0, extra[k], 0.0, 0.0])
        offs.append(0.0)
        k += 1
    for row in rows:
        row.append(0.0)
    out = np.array(rows, dtype=float)
    out[0, ROW_GENERAL] = 1.0 if non_tip else 0.0
    return out, np.array(offs, dtype=float)


def check_last_link_points(walls, n: int, what: str = "walls") -> None:
    """Refuse a controller wall whose point is not on the last link: the tip, the elbow
    (the joint before the last link) or a point at a fraction of the last link (issue 32).
    The reference places such a point from the end effector's circle X^nc(t) and the
    orientation phi^nc(t) of the last link (:class:`controllers.config.CircleReference`),
    which fixes its path without inverse kinematics; a point further from the tip would
    need the whole posture as the reference."""
    for i, w in enumerate(walls):
        pt = w.points[0]
        link = pt.resolve(n)
        if not (link == n - 1 or (link == n - 2 and pt.s == 1.0)):
            raise ConfigError(
                f"{what}[{i}] ({w.name or f'wall {i}'!r}) constrains the point {pt.name!r} "
                f"(link {link}, s = {pt.s:g}), but the tracking controller handles points "
                f"of the last link only: the tip, the elbow (the joint before the last "
                f"link) or ContactPoint(link={n - 1}, s) [issue 32]. Use one of these, or "
                f"simulate other points with sim.Simulator.")


def check_dimensions(n: int, m: int) -> None:
    """Refuse m > n (more constraints than degrees of freedom) and n < 2 (the paper
    coordinates hold the end-effector position, two coordinates [MB08, §3])."""
    if m > n:
        raise ConfigError(
            f"m = {m} walls exceed n = {n} degrees of freedom: the gaps cannot all be "
            f"independent coordinates [MB08, §3]. Use at most {n} walls or a longer arm."
        )
    if n < 2:
        raise ConfigError(
            f"the tracking controller needs an arm with n >= 2 joints, got n = {n}: its "
            f"paper coordinates q hold the end-effector position (x, y) or the gaps and the "
            f"position along the wall, two coordinates [MB08, §3], and a circle in the "
            f"plane needs two degrees of freedom. Use ArmConfig.two_link() or a longer arm."
        )


#: Conditioning bound of a corner (see :func:`check_walls`): the end effector moves by up
#: to ``depth_max / sigma_min(R)`` when both gaps change by ``depth_max``; this must stay
#: below this fraction of the radial width of the arm's regular workspace.
WEDGE_FRACTION = 1.0


def check_walls(arm: ArmConfig, walls, config=None) -> None:
    """Construction-time checks of a task's walls for :class:`TrackingController`.

    * every wall is a :class:`sim.Wall` with one point (:func:`split_points`), on the
      last link (:func:`check_last_link_points`: the tip, the elbow, a point between);
      the admissible set is not empty and is within the arm's reach
      (:func:`sim.config.check_wall_set`);
    * two walls must not be nearly parallel. With ``R`` the matrix of the unit normals
      (the gap part of ``q = Q(theta)``), ``sigma_min(R) = sqrt(1 - |n_1 . n_2|)`` and a
      change ``dg`` of the gaps moves the end effector by up to ``|dg| / sigma_min(R)``.
      The controller designs gap excursions up to ``depth_max`` (the penetration of q_d*
      [MB08, (14)]); so we require ``sqrt(2) depth_max / sigma_min(R) <= WEDGE_FRACTION
      (r_max - r_min)``, the radial width of the regular workspace (``r_max = l_1 + ... -
      margin``, ``r_min`` the inner singular radius + margin): for the default depth_max =
      0.05 m and the two-link arm (width 0.96 m), sigma_min(R) >= 0.074, i.e. an angle of
      at least 0.104 rad (6.0 degrees) between the walls. A narrower wedge makes
      T(q) = Jq^{-T} so ill-conditioned that a tracking error of the designed depth asks
      for a posture out of reach (a NaN torque seconds into the run, before this check);
    * ``e = 1`` on a wall is warned about: the accumulation of impacts of a transition
      [MB08, Prop. 1] is finite only for e < 1 (its duration is a geometric series in e),
      so with e = 1 a transition may never end and lambda[I] is then undefined (None).
    """
    from sim.config import check_wall_set

    walls = tuple(walls)
    for i, w in enumerate(walls):
        if not isinstance(w, Wall):
            raise ConfigError(f"walls[{i}] must be a sim.Wall, got {type(w).__name__}.")
    walls = split_points(walls, arm.n)
    check_last_link_points(walls, arm.n)
    check_wall_set(walls, float(arm.reach))
    same_point = len(walls) == 2 and (wall_point(walls[0], arm.n)
                                      == wall_point(walls[1], arm.n))
    if same_point:
        n1, n2 = np.array(walls[0].normal), np.array(walls[1].normal)
        cos = float(abs(n1 @ n2))
        sigma = math.sqrt(max(0.0, 1.0 - cos))
        depth = float(getattr(config, "depth_max", 0.05))
        lengths = arm.lengths
        margin = 0.02
        r_max = sum(lengths) - margin
        r_min = max(0.0, 2 * max(lengths) - sum(lengths)) + margin
        width = max(r_max - r_min, 1e-12)
        need = math.sqrt(2.0) * depth / (WEDGE_FRACTION * width)
        if sigma < need:
            angle = math.degrees(math.acos(min(1.0, cos)))
            move = math.sqrt(2.0) * depth / max(sigma, 1e-300)
            min_angle = math.degrees(math.acos(max(0.0, 1.0 - need * need)))
            raise ConfigError(
                f"the wall normals {walls[0].normal} and {walls[1].normal} are dependent or "
                f"nearly parallel (angle {angle:.4g} degrees between the wall lines, "
                f"sigma_min(R) = {sigma:.3g}): a gap change of depth_max = {depth:g} m "
                f"would move the end effector by up to {move:.3g} m, more than the"
                f" {width:.3g} m radial width of the workspace [MB08, §3, footnote "
                f"1]. Use walls that meet at a corner at an angle of at least "
                f"{min_angle:.3g} degrees (sigma_min(R) >= {need:.3g}), or a smaller "
                f"depth_max."
            )
    elastic = [w.name or f"wall {i}" for i, w in enumerate(walls) if w.e >= 1.0]
    if elastic:
        warnings.warn(
            f"restitution e = 1 on {', '.join(repr(x) for x in elastic)}: the accumulation "
            f"of impacts of a transition is finite only for e < 1 [MB08, Prop. 1], so a "
            f"transition may never end (lambda[I] is then None). Use e < 1, e.g. 0.9.",
            RuntimeWarning, stacklevel=3)


@callee
def _point_row(model, model_work, dtheta, r, R, c, q, Jq, dJq, Jd):
    """Row ``r`` of :func:`paper_coordinates` for a point that is not the tip (issue 32):
    ``q_r = a . p_{k,s} - c_r`` with its Jacobian and the Jacobian's derivative (the
    kernels of :mod:`sim.model`). A real call, not inlined: the tasks with every wall on
    the tip never take it, and the closed loop's compile does not grow with it."""
    n = model.n
    link = np.int64(R[r, ROW_LINK])
    s = R[r, ROW_S]
    ax = R[r, ROW_AX]
    ay = R[r, ROW_AY]
    if s == 1.0:
        px = model_work.o[link + 1, 0]
        py = model_work.o[link + 1, 1]
    else:
        d = s * model.l[link]
        px = model_work.o[link, 0] + d * model_work.cphi[link]
        py = model_work.o[link, 1] + d * model_work.sphi[link]
    q[r] = ax * px + ay * py - c[r]
    for k in range(link + 1):
        Jq[r, k] = ax * -(py - model_work.o[k, 1]) + ay * (px - model_work.o[k, 0])
    for k in range(link + 1, n):
        Jq[r, k] = 0.0
    point_jacobian_dot(model, model_work, dtheta, link, s, Jd)
    for k in range(n):
        dJq[r, k] = ax * Jd[0, k] + ay * Jd[1, k]


@inlined
def paper_coordinates(model, model_work, theta, dtheta, R, c, q, dq, Jq, dJq, Jd):
    """q = Q(theta), dq, Jq = dq/dtheta (n, n) and its time derivative dJq (n, n).

    ``R`` (n, N_ROW) and ``c`` (n,) are the coordinate rows of :func:`coordinate_rows`:
    a row with ``R[r, ROW_LINK] >= 0`` is ``q_r = a . p(theta) - c_r`` for the point at
    fraction ``R[r, ROW_S]`` of link ``R[r, ROW_LINK]`` (a wall gap, or the tip's position
    along a wall); ``ROW_LINK = -1`` is the orientation ``phi = theta_1 + ... + theta_n``
    and ``-2 - k`` the joint angle ``theta_k``. The tip's rows are computed as before
    issue 32 (its Jacobian's derivative once, :func:`sim.model.jacobian_dot`); a row on
    another point by :func:`_point_row`. Needs :func:`sim.model.kinematics` of ``theta``
    in ``model_work``. ``Jd`` is (2, n) scratch.
    """
    n = model.n
    px = model_work.o[n, 0]
    py = model_work.o[n, 1]
    if R[0, ROW_GENERAL] == 0.0:
        # every wall on the tip: rows 0-1 the frame q_pos = R p - c, then phi and the
        # joint angles (the code before issue 32, straight-line)
        q[0] = R[0, 0] * px + R[0, 1] * py - c[0]
        q[1] = R[1, 0] * px + R[1, 1] * py - c[1]
        for k in range(n):
            jx = -(py - model_work.o[k, 1])
            jy = px - model_work.o[k, 0]
            Jq[0, k] = R[0, 0] * jx + R[0, 1] * jy
            Jq[1, k] = R[1, 0] * jx + R[1, 1] * jy
        jacobian_dot(model, model_work, dtheta, Jd)
        for k in range(n):
            dJq[0, k] = R[0, 0] * Jd[0, k] + R[0, 1] * Jd[1, k]
            dJq[1, k] = R[1, 0] * Jd[0, k] + R[1, 1] * Jd[1, k]
        if n >= 3:
            acc = 0.0
            for k in range(n):
                acc += theta[k]
                Jq[2, k] = 1.0
                dJq[2, k] = 0.0
            q[2] = acc
            for r in range(3, n):
                for k in range(n):
                    Jq[r, k] = 0.0
                    dJq[r, k] = 0.0
                Jq[r, r - 3] = 1.0
                q[r] = theta[r - 3]
        for r in range(n):
            acc = 0.0
            for k in range(n):
                acc += Jq[r, k] * dtheta[k]
            dq[r] = acc
        return
    tip_jd = False
    for r in range(n):
        kind = R[r, ROW_LINK]
        if kind >= 0.0:
            if kind != n - 1.0 or R[r, ROW_S] != 1.0:
                _point_row(model, model_work, dtheta, r, R, c, q, Jq, dJq, Jd)
                tip_jd = False  # Jd now holds another point's derivative
                continue
            ax = R[r, ROW_AX]
            ay = R[r, ROW_AY]
            q[r] = ax * px + ay * py - c[r]
            for k in range(n):
                jx = -(py - model_work.o[k, 1])
                jy = px - model_work.o[k, 0]
                Jq[r, k] = ax * jx + ay * jy
            if not tip_jd:
                jacobian_dot(model, model_work, dtheta, Jd)
                tip_jd = True
            for k in range(n):
                dJq[r, k] = ax * Jd[0, k] + ay * Jd[1, k]
        elif kind == -1.0:
            acc = 0.0
            for k in range(n):
                acc += theta[k]
                Jq[r, k] = 1.0
                dJq[r, k] = 0.0
            q[r] = acc
        else:
            j = np.int64(-2.0 - kind)
            for k in range(n):
                Jq[r, k] = 0.0
                dJq[r, k] = 0.0
            Jq[r, j] = 1.0
            q[r] = theta[j]
    for r in range(n):
        acc = 0.0
        for k in range(n):
            acc += Jq[r, k] * dtheta[k]
        dq[r] = acc


class PaperCoordinates:
    """Python-level paper coordinates of an arm with walls, for analysis and tests.

    >>> from sim import ArmConfig, Wall
    >>> pc = PaperCoordinates(ArmConfig.two_link(), [Wall.floor()])
    >>> q = pc.Q([0.9, -1.6])          # (gap to the floor, x)
    """

    def __init__(self, arm: ArmConfig | Model, walls=()):
        self.model = arm if isinstance(arm, Model) else Model(arm)
        if self.model.params.kind != KIND_ARM:
            raise ConfigError("paper coordinates are defined for planar arms (ArmConfig).")
        self.walls = tuple(walls)
        for i, w in enumerate(self.walls):
            if not isinstance(w, Wall):
                raise ConfigError(f"walls[{i}] must be a sim.Wall, got {type(w).__name__}.")
        self.n = self.model.n
        self.walls = split_points(self.walls, self.n)
        self.m = len(self.walls)
        check_dimensions(self.n, self.m)
        #: all walls on the tip: the coordinates before issue 32, with the frame
        #: ``q_pos = R p - c`` of the end effector's position
        self.tip_only = all(w.points[0].is_tip(self.n) for w in self.walls)
        if self.tip_only:
            self.R, self.c = coordinate_frame(self.walls)
        else:
            check_last_link_points(self.walls, self.n)
            self.R = self.c = None
        #: the rows of q = Q(theta) (:func:`coordinate_rows`), what the kernels read
        self.rows, self.offsets = coordinate_rows(self.model.config, self.walls)

    def _eval(self, theta, dtheta=None):
        th = as_finite_vector(theta, self.n, "theta")
        dth = np.zeros(self.n) if dtheta is None else as_finite_vector(dtheta, self.n,
                                                                        "dtheta")
        from sim.model import kinematics
        wk = self.model._wk
        kinematics(self.model.params, th, wk)
        q, dq = np.zeros(self.n), np.zeros(self.n)
        Jq, dJq = np.zeros((self.n, self.n)), np.zeros((self.n, self.n))
        paper_coordinates(self.model.params, wk, th, dth, self.rows, self.offsets, q, dq, Jq,
                          dJq, np.zeros((2, self.n)))
        return q, dq, Jq, dJq

    def Q(self, theta) -> np.ndarray:
        """q = Q(theta): wall gaps first [m], then the complementary coordinates."""
        return self._eval(theta)[0]

    def dq(self, theta, dtheta) -> np.ndarray:
        return self._eval(theta, dtheta)[1]

    def jacobian(self, theta) -> np.ndarray:
        """Jq(theta) = dQ/dtheta, shape (n, n)."""
        return self._eval(theta)[2]

    def jacobian_dot(self, theta, dtheta) -> np.ndarray:
        return self._eval(theta, dtheta)[3]

    def T(self, theta) -> np.ndarray:
        """T(q) = Jq^{-T}: joint torques U give the generalised force T(q) U in q [MB08, (10)]."""
        return np.linalg.inv(self.jacobian(theta)).T

    def M_q(self, theta) -> np.ndarray:
        Ji = np.linalg.inv(self.jacobian(theta))
        return Ji.T @ self.model.M(theta) @ Ji

    def C_q(self, theta, dtheta) -> np.ndarray:
        _, _, Jq, dJq = self._eval(theta, dtheta)
        Ji = np.linalg.inv(Jq)
        M = self.model.M(theta)
        return Ji.T @ (self.model.C(theta, dtheta) - M @ Ji @ dJq) @ Ji

    def G_q(self, theta) -> np.ndarray:
        return self.T(theta) @ self.model.G(theta)

    def inverse(self, q, *, elbow: int = -1, theta_guess=None, tol: float = 1e-12,
                max_iter: int = 50) -> np.ndarray:
        """theta with Q(theta) = q (Newton iterations from an analytic two-link guess).

        ``elbow = -1`` selects the theta_2 < 0 branch of the paper's examples.
        """
        q = as_finite_vector(q, self.n, "q")
        if theta_guess is None and not self.tip_only:
            raise ConfigError(
                "inverse() of coordinates with a wall on another point than the tip needs "
                "theta_guess (no closed-form first guess): pass e.g. the posture of the "
                "end effector's position and orientation, as "
                "TrackingController.initial_state_on_reference does.")
        pos = np.linalg.solve(self.R, q[:2] + self.c) if self.tip_only else None
        th = np.asarray(theta_guess, float) if theta_guess is not None else \
            self._initial_guess(pos, q, elbow)
        for _ in range(max_iter):
            r = self.Q(th) - q
            if np.max(np.abs(r)) < tol:
                return th
            th = th - np.linalg.solve(self.jacobian(th), r)
        raise ConfigError(
            f"no joint configuration reaches q = {q.tolist()} (end effector at "
            f"{pos.tolist() if pos is not None else 'unknown'}): Newton iterations did not "
            f"converge. The target is outside "
            f"the workspace or needs an impossible posture."
        )

    def _initial_guess(self, pos, q, elbow):
        lengths = self.model.config.lengths
        n = self.n
        if n == 2:
            l1, l2 = lengths
            target = pos
        else:
            phi = q[2]
            head = np.array(q[3:]) if n > 3 else np.zeros(0)
            # position of the base of the last three links
            ox, oy = 0.0, 0.0
            acc = 0.0
            for k in range(n - 3):
                acc += head[k]
                ox += lengths[k] * math.cos(acc)
                oy += lengths[k] * math.sin(acc)
            wrist = pos - lengths[-1] * np.array([math.cos(phi), math.sin(phi)])
            target = wrist - np.array([ox, oy])
            l1, l2 = lengths[-3], lengths[-2]
        d2 = float(target @ target)
        cos2 = (d2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
        if abs(cos2) > 1.0:
            raise ConfigError(
                f"the target end-effector position {pos.tolist()} is out of reach "
                f"(needs cos(theta) = {cos2:.3f}, outside [-1, 1]): an impossible posture."
            )
        t2 = elbow * math.acos(cos2)
        t1 = math.atan2(target[1], target[0]) - math.atan2(l2 * math.sin(t2),
                                                             l1 + l2 * math.cos(t2))
        if n == 2:
            return np.array([t1, t2])
        head = list(q[3:])
        t1 -= float(np.sum(head))
        t3 = q[2] - float(np.sum(head)) - t1 - t2
        return np.array(head + [t1, t2, t3])
