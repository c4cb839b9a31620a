"""Theorem 1 bookkeeping: the sufficient conditions of [MB08, Prop. 1 / Theorem 1], per
transition I_k, from the statistics the compiled loop records and the run's trace.

Theorem 1 proves practical weak stability by checking the conditions of Prop. 1 with
constants built in its proof. :func:`certificate` evaluates each of them on one transition:

* (a) lambda[I_k] < inf: the transition ended (t_f finite);
* (b) V decreases at least as ``exp(-gamma t)`` on the flow outside [t0, t_inf], with gamma
  of the proof, ``1/gamma = max{lmax (1 + 2 g2) / (2 g1), (lmax (g2 + 2) + 2 g1) / (2 g1 g2)}``:
  checked at the instants the table records, ``V(t0-) <= exp(-gamma (t0 - tau0)) V(tau0)`` and
  ``V(tau0 of the next transition) <= exp(-gamma (tau0' - t_f)) V(t_f)``;
* (c) the flow between impacts, ``sum_l [V(t_{l+1}-) - V(t_l+)]`` (the compiled loop sums V's
  change over every step of [t0, t_inf) without an impact), against the bound of the proof,
  ``gamma1 gamma2 d sqrt(p) eps`` with d the depth of q_d* and eps = ||q_p(t0)|| (the
  p_eps-impact's epsilon, measured). With the printed depth d = phi V^(1/3)(tau0) this is
  ``K1 V^(1/3)(tau0)``, K1 = sqrt(p) gamma1 gamma2 phi eps [MB08, proof of Th. 1 (c)];
* (d) V(tau0) <= 1;
* (e) ``sum_l sigma_V(t_l) <= K2 V^(1/6)(tau0) + xi`` with K, K', K2, xi of the proof
  ([MB08, (29), (38)]), and (35): every later jump sigma_V(t_l), l >= 1, is <= 0.

Measured inputs, stated as such: eps (the gap at t0), and lmin, lmax, the extreme
eigenvalues of M_q = Jq^-T M Jq^-1 over the trace samples of the transition (over the
reference postures when the run kept no trace there). For the depth laws with bounds, phi
is replaced by the phi the printed law would need to give the depth used,
``phi_eff = d / V^(1/3)(tau0)``.

Where the paper contradicts itself, the arithmetic of the proof is followed and the
printed claim reported beside it: the proof of (c) ends with ``K1 V^(1/3)`` (phi V^(1/3)
times eps) but states p1 = 2/3; Theorem 1's R uses ``exp(-gamma (t_f - t0))`` where
Prop. 1 has ``exp(-gamma (t_f - t_inf))``.
"""

from __future__ import annotations

import math

import numpy as np

#: Relative and absolute slack of the numerical checks (V is computed in float64 at the
#: sampled instants of a time-stepping scheme).
REL_TOL = 1e-6
ABS_TOL = 1e-12
#: At most this many trace samples per transition enter the bounds of M_q.
MAX_SAMPLES = 64


def gamma_of(lam_max: float, gamma1: float, gamma2: float) -> float:
    """gamma of condition (b), [MB08, proof of Th. 1 (b)]."""
    inv = max(lam_max * (1.0 + 2.0 * gamma2) / (2.0 * gamma1),
              (lam_max * (gamma2 + 2.0) + 2.0 * gamma1) / (2.0 * gamma1 * gamma2))
    return 1.0 / inv


def proof_constants(*, gamma1, gamma2, phi, psi, eps, descent, p, lam_min, lam_max) -> dict:
    """K, K' of (28)-(29), K1 of (c), K2 and xi of (e) [MB08, proof of Lemma 1, Th. 1].

    ``descent`` = tau1 - tau0 - delta [s]; ``p`` = number of approached walls."""
    D = descent
    K = 6.0 * math.sqrt(p * psi * eps) / D
    Kp = 6.0 * math.sqrt(p) / D * math.sqrt(
        (1.0 / math.sqrt(gamma1 * gamma2) + phi) * (phi + psi) + eps * phi)
    r = math.sqrt(gamma2 / gamma1)
    a = math.sqrt(2.0 / lam_min)
    K1 = math.sqrt(p) * gamma1 * gamma2 * phi * eps
    K2 = lam_max * (3.0 * K * Kp + 1.5 * Kp ** 2 + 0.5 * gamma2 * r
                    + math.sqrt(2.0 * gamma2 / (lam_min * gamma1)) + 2.0 * gamma2 / gamma1
                    + (Kp + K) * (3.0 * r + a) + eps * gamma2 * (2.0 * r + a + Kp))
    xi = 1.5 * K ** 2 + gamma2 * eps * K + 0.5 * gamma2 ** 2 * eps ** 2
    return {"K": K, "K_prime": Kp, "K1": K1, "K2": K2, "xi": xi}


def _le(a: float, b: float) -> bool:
    return a <= b + REL_TOL * abs(b) + ABS_TOL


def mass_bounds(result, t_start: float, t_end: float) -> tuple[float, float, str]:
    """(lmin, lmax, where) of M_q over the trace samples in [t_start, t_end] (at most
    :data:`MAX_SAMPLES` of them, evenly spaced)."""
    tr = result.trace
    coords = result.controller.coords
    t = np.asarray(tr.t)
    sel = np.flatnonzero((t >= t_start) & (t <= t_end))
    where = "trace samples of I_k"
    if sel.size > MAX_SAMPLES:
        sel = sel[np.linspace(0, sel.size - 1, MAX_SAMPLES).round().astype(int)]
    if sel.size:
        thetas = np.asarray(tr.theta)[sel]
    else:
        ctl = result.controller
        ts = np.linspace(0.0, ctl.reference.period, 73)
        thetas = [ctl.initial_state_on_reference(t=float(x)) for x in ts]
        where = "reference postures (no trace sample in I_k)"
    lo, hi = math.inf, 0.0
    for th in thetas:
        ev = np.linalg.eigvalsh(coords.M_q(np.asarray(th)))
        lo, hi = min(lo, float(ev[0])), max(hi, float(ev[-1]))
    return lo, hi, where


def certificate(result, row: dict, next_row: dict | None) -> dict:
    """Theorem 1's sufficient conditions on one transition ``row`` (a dict of
    :func:`controllers.closed_loop.transition_row`); ``next_row``: the next transition of
    the run (for (b) between transitions), or None."""
    cfg = result.controller.config
    g1, g2 = cfg.gamma1, cfg.gamma2
    out: dict = {"a": row["t_f"] is not None}
    if not out["a"] or row["t0"] is None or row["V_tau0"] is None or row["eps_t0"] is None:
        out["held"] = False
        out["why"] = "the transition did not end (t_f not reached)"
        return out
    p = len(row["walls"])
    V0 = row["V_tau0"]
    lmin, lmax, where = mass_bounds(result, row["tau0"], row["t_f"])
    gamma = gamma_of(lmax, g1, g2)
    depth = row["depth"]
    if not V0 > 0.0:
        out["held"] = False
        out["why"] = "V(tau0) = 0: the constants of the proof are not defined"
        return out
    phi_eff = depth / V0 ** (1.0 / 3.0)
    eps = row["eps_t0"]
    kc = proof_constants(gamma1=g1, gamma2=g2, phi=phi_eff, psi=cfg.psi, eps=eps,
                         descent=cfg.descent, p=p, lam_min=lmin, lam_max=lmax)
    # (b) at the recorded instants
    b_app = row["V_t0_minus"] <= math.exp(-gamma * (row["t0"] - row["tau0"])) * V0 \
        + REL_TOL * V0 + ABS_TOL
    b_next = None
    if next_row is not None and next_row["V_tau0"] is not None and row["V_t_f"] is not None:
        b_next = _le(next_row["V_tau0"],
                     math.exp(-gamma * (next_row["tau0"] - row["t_f"])) * row["V_t_f"])
    # (c) the flow between impacts on [t0, t_inf)
    flow = row["flow_V_sum"]
    if row["V_t_f"] is not None and row["V_t_inf"] is not None:
        flow -= row["V_t_f"] - row["V_t_inf"]   # [t_inf, t_f] belongs to (b)
    bound_c = math.sqrt(p) * g1 * g2 * depth * eps     # = K1 V^(1/3)(tau0)
    bound_c_printed = kc["K1"] * V0 ** (2.0 / 3.0)     # the paper's stated p1 = 2/3
    # (e) the jumps
    sig_first = row["sigma_V_first"] or 0.0
    sig_sum = sig_first + (row["sigma_V_rest"] or 0.0)
    bound_e = kc["K2"] * V0 ** (1.0 / 6.0) + kc["xi"]
    rest_max = row["sigma_V_rest_max"]
    c35 = rest_max is None or rest_max <= ABS_TOL
    t_inf = row["t_inf"] if row["t_inf"] is not None else row["t_f"]
    delta_gx = math.exp(-gamma * (row["t_f"] - t_inf)) * (1.0 + kc["K1"] + kc["K2"] + kc["xi"])
    rho = min(lmin / 2.0, g1 * g2)
    out.update(
        lam_min=lmin, lam_max=lmax, mass_bounds_from=where, gamma=gamma, eps=eps,
        phi_eff=phi_eff, p=p, **kc,
        b_approach=bool(b_app), b_next=b_next,
        flow_between_impacts=flow, bound_c=bound_c, c=bool(_le(flow, bound_c)),
        c_with_printed_p1=bool(_le(flow, bound_c_printed)),
        d=bool(V0 <= 1.0),
        sigma_V_sum=sig_sum, bound_e=bound_e, e=bool(_le(sig_sum, bound_e)),
        eq35=bool(c35), sigma_V_rest_max=rest_max,
        delta_gamma_xi=delta_gx, V_t_f_below_delta=bool(_le(row["V_t_f"] or 0.0, delta_gx)),
        R=math.sqrt(delta_gx / rho),
        R_theorem=math.sqrt(math.exp(-gamma * (row["t_f"] - row["t0"]))
                            * (1.0 + kc["K1"] + kc["K2"] + kc["xi"]) / rho),
    )
    conds = [out["a"], out["b_approach"], b_next is not False, out["c"], out["d"], out["e"]]
    out["held"] = bool(all(conds))
    failed = [name for name, ok in zip(("a", "b (approach)", "b (to the next tau0)", "c", "d",
                                        "e"), conds, strict=True) if not ok]
    out["why"] = "all sufficient conditions held" if not failed else (
        "failed: " + ", ".join(failed))
    return out


def certificates(result) -> list[dict]:
    """One certificate per transition of ``result`` (in the order of its rows)."""
    rows = [result._row_dict(r) for r in result.transitions]
    order = sorted(range(len(rows)), key=lambda i: rows[i]["tau0"])
    nxt = {order[j]: rows[order[j + 1]] for j in range(len(order) - 1)}
    return [certificate(result, rows[i], nxt.get(i)) for i in range(len(rows))]


def approach_time(*, delta: float, descent: float, depth: float, a0: float) -> float:
    """Closed-form t0 - tau0 of a perfectly tracked approach [MB08, (14)-(15)]: the
    deceleration lasts delta, then the cubic ``q_d*(t') = (a0 + d)(2 t'^3 - 3 t'^2) + a0``
    reaches the wall (q_d* = 0) at ``3 t'^2 - 2 t'^3 = a0 / (a0 + d)``, so
    ``t0 - tau0 = delta + descent t'``. ``a0`` = q_p^nc(tau0) (<= psi by (17)), ``d`` the
    depth [m]."""
    if not (a0 >= 0.0 and depth > 0.0):
        raise ValueError(f"need a0 >= 0 and depth > 0, got a0={a0}, depth={depth}.")
    r = a0 / (a0 + depth)
    t_prime = 0.5 - math.sin(math.asin(1.0 - 2.0 * r) / 3.0)  # inverse of 3t² - 2t³ on [0, 1]
    return delta + descent * t_prime


__all__ = ["certificate", "certificates", "gamma_of", "proof_constants", "mass_bounds",
           "approach_time"]
