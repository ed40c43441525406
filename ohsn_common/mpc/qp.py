"""The MPC as a sparse QP: fixed sparsity pattern per (horizon, pedestrian slots), numba fill.

Decision vector z = [u_0, x_1, u_1, x_2, ..., u_{h-1}, x_h, s_(0,0)..s_(N-1,h-1)]
(interleaved so the KKT system is banded), with u = (v, omega), x = (px, py,
theta) and one CBF slack per step k, shared by that step's pedestrian rows
(an exact L-infinity penalty per step). Per step, not per pedestrian, so that
an unavoidable violation late in the horizon does not loosen the next step;
priced by step (near steps dearer), so that when the crowd leaves no feasible
plan the QP gives up the far future first. A slack per row was measured too:
the same success rate at twice the solve time (PIQP's time grows with the
variable count); a second, dearer slack tier for contact bought nothing. PIQP solves

    min ½ zᵀPz + cᵀz   s.t.  Az = b,  h_l <= Gz <= h_u,  x_l <= z <= x_u.

One kernel (`fill_qp`) writes every matrix entry as a (row, col, value)
triplet in a fixed order that depends only on (h, N); the layout turns the
triplets into CSC once, and every later solve only permutes new values into
the same CSC arrays (ohsn_common/mpc/solver.py, which holds the PIQP solver).

Convexity: the Gaussian social cost (eq 15) is not convex. Around the
reference it is replaced by its gradient plus the positive part of its
Hessian (the radial eigenvalue when positive, the tangential one dropped),
a convex local model that pushes outwards and never rewards staying close.
The CBF rows (eqs 16–17) use h linearised at the reference: the tangent
half-space of the inflated disc, which lies inside the true safe set because
the distance is convex.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ohsn_common.mpc.config import MpcConfig

INF = 1e30  # PIQP treats |bound| >= 1e30 as no bound


def n_vars(h: int, n_slots: int) -> int:
    return 6 * h


@njit(cache=True)
def _put(rows, cols, vals, k, r, c, v):
    rows[k] = r
    cols[k] = c
    vals[k] = v
    return k + 1


@njit(cache=True, inline="always")
def _social_cost(hxx, hxy, hyy, cx, cy, px, py, qx, qy, coop, eta, sig_c, sig_n):
    """Add the convexified Gaussian social cost of one person at one step, around the reference
    p̄, to the position block (hxx, hxy, hyy, cx, cy); returns the block."""
    rx = px - qx
    ry = py - qy
    d2 = rx * rx + ry * ry
    for comp in range(2):
        if comp == 0:
            wt = eta * coop
            s2 = sig_c * sig_c
        else:
            wt = eta * (1.0 - coop)
            s2 = sig_n * sig_n
        if wt <= 0.0 or d2 > 16.0 * s2:
            continue  # exp(-16) is below anything that matters
        e = wt * math.exp(-d2 / s2)
        gx = -2.0 * e * rx / s2
        gy = -2.0 * e * ry / s2
        lam = e * (4.0 * d2 / (s2 * s2) - 2.0 / s2)  # radial curvature
        hx = hy = hxy_ = 0.0
        if lam > 0.0 and d2 > 1e-12:
            hx = lam * rx * rx / d2
            hy = lam * ry * ry / d2
            hxy_ = lam * rx * ry / d2
        hxx += hx
        hyy += hy
        hxy += hxy_
        # gradᵀ(p - p̄) + ½(p - p̄)ᵀH(p - p̄)  ->  c += grad - H p̄
        cx += gx - (hx * px + hxy_ * py)
        cy += gy - (hxy_ * px + hy * py)
    return hxx, hxy, hyy, cx, cy


@njit(cache=True, inline="always")
def _fill_cost(h, ref_x, u_prev, target, w_target, ped_traj, ped_coop, w, p_rows, p_cols,
               p_vals, c, x_l, x_u):  # fmt: skip
    """P (upper triangle) and c: input effort and smoothness, target tracking, social cost,
    the heading's proximal term, the slacks' price; the slacks' bounds. Returns nnz P."""
    r_v, r_w, r_dv, r_dw = w[3], w[4], w[5], w[6]
    eta, sig_c, sig_n = w[7], w[8], w[9]
    slack_lin, slack_quad, theta_prox, slack_decay = w[11], w[12], w[13], w[15]
    n = ped_traj.shape[0]
    kp = 0
    for k in range(h):
        iv = 5 * k
        iw = iv + 1
        diag_v = 2.0 * r_v + 2.0 * r_dv * (2.0 if k < h - 1 else 1.0)
        diag_w = 2.0 * r_w + 2.0 * r_dw * (2.0 if k < h - 1 else 1.0)
        if k > 0:
            kp = _put(p_rows, p_cols, p_vals, kp, iv - 5, iv, -2.0 * r_dv)
        kp = _put(p_rows, p_cols, p_vals, kp, iv, iv, diag_v)
        if k > 0:
            kp = _put(p_rows, p_cols, p_vals, kp, iw - 5, iw, -2.0 * r_dw)
        kp = _put(p_rows, p_cols, p_vals, kp, iw, iw, diag_w)
        if k == 0:
            c[iv] += -2.0 * r_dv * u_prev[0]
            c[iw] += -2.0 * r_dw * u_prev[1]
        # Position block of x_{k+1}: target tracking + convexified social cost.
        ipx = iv + 2
        ipy = iv + 3
        ith = iv + 4
        wk = w_target[k]
        hxx = 2.0 * wk
        hxy = 0.0
        hyy = 2.0 * wk
        cx = -2.0 * wk * target[k, 0]
        cy = -2.0 * wk * target[k, 1]
        px = ref_x[k + 1, 0]
        py = ref_x[k + 1, 1]
        for i in range(n):
            hxx, hxy, hyy, cx, cy = _social_cost(
                hxx, hxy, hyy, cx, cy, px, py, ped_traj[i, k + 1, 0], ped_traj[i, k + 1, 1],
                ped_coop[i], eta, sig_c, sig_n,
            )  # fmt: skip
        kp = _put(p_rows, p_cols, p_vals, kp, ipx, ipx, hxx)
        kp = _put(p_rows, p_cols, p_vals, kp, ipx, ipy, hxy)
        kp = _put(p_rows, p_cols, p_vals, kp, ipy, ipy, hyy)
        # Heading is free; a tiny proximal term keeps P definite without biasing it.
        kp = _put(p_rows, p_cols, p_vals, kp, ith, ith, 2.0 * theta_prox)
        c[ipx] += cx
        c[ipy] += cy
        c[ith] += -2.0 * theta_prox * ref_x[k + 1, 2]
    for k in range(h):
        j = 5 * h + k
        kp = _put(p_rows, p_cols, p_vals, kp, j, j, 2.0 * slack_quad)
        c[j] = slack_lin * slack_decay**k
        x_l[j] = 0.0
        x_u[j] = INF if n > 0 else 0.0
    return kp


@njit(cache=True, inline="always")
def _fill_dynamics(h, x0, ref_x, ref_u, dt, a_rows, a_cols, a_vals, b):
    """A z = b: the midpoint unicycle linearised at the reference. Returns nnz A."""
    ka = 0
    for k in range(h):
        iv = 5 * k
        iw = iv + 1
        vb = ref_u[k, 0]
        thm = ref_x[k, 2] + 0.5 * ref_u[k, 1] * dt
        cs = math.cos(thm)
        sn = math.sin(thm)
        r0 = 3 * k
        nx = iv + 2  # x_{k+1}
        ox = iv - 3  # x_k (k >= 1)
        ka = _put(a_rows, a_cols, a_vals, ka, r0, nx, 1.0)
        if k > 0:
            ka = _put(a_rows, a_cols, a_vals, ka, r0, ox, -1.0)
            ka = _put(a_rows, a_cols, a_vals, ka, r0, ox + 2, vb * dt * sn)
        ka = _put(a_rows, a_cols, a_vals, ka, r0, iv, -dt * cs)
        ka = _put(a_rows, a_cols, a_vals, ka, r0, iw, 0.5 * vb * dt * dt * sn)
        ka = _put(a_rows, a_cols, a_vals, ka, r0 + 1, nx + 1, 1.0)
        if k > 0:
            ka = _put(a_rows, a_cols, a_vals, ka, r0 + 1, ox + 1, -1.0)
            ka = _put(a_rows, a_cols, a_vals, ka, r0 + 1, ox + 2, -vb * dt * cs)
        ka = _put(a_rows, a_cols, a_vals, ka, r0 + 1, iv, -dt * sn)
        ka = _put(a_rows, a_cols, a_vals, ka, r0 + 1, iw, -0.5 * vb * dt * dt * cs)
        ka = _put(a_rows, a_cols, a_vals, ka, r0 + 2, nx + 2, 1.0)
        if k > 0:
            ka = _put(a_rows, a_cols, a_vals, ka, r0 + 2, ox + 2, -1.0)
        ka = _put(a_rows, a_cols, a_vals, ka, r0 + 2, iw, -dt)
        b[r0] = vb * dt * sn * thm
        b[r0 + 1] = -vb * dt * cs * thm
        b[r0 + 2] = 0.0
        if k == 0:
            # x_0 is data: move A_0 x_0 to the right-hand side.
            b[r0] += x0[0] - vb * dt * sn * x0[2]
            b[r0 + 1] += x0[1] + vb * dt * cs * x0[2]
            b[r0 + 2] += x0[2]

    return ka


@njit(cache=True, inline="always")
def _cbf_row(i, k, x0, ref_x, ped_traj, ped_radius, one_m_g):
    """The DTCBF row of person i at step k, linearised at the reference:
    n_{k+1}ᵀ p_{k+1} - (1-γ) n_kᵀ p_k + s_k >= rhs. Returns (ex, ey, fx, fy, rhs): the
    coefficients of p_{k+1} and of p_k (zero at k = 0, where p_0 is data) and the right side."""
    nqx, nqy, fx, fy = 0.0, 0.0, 0.0, 0.0
    rad = ped_radius[i, k + 1]
    q1x = ped_traj[i, k + 1, 0]
    q1y = ped_traj[i, k + 1, 1]
    dx = ref_x[k + 1, 0] - q1x
    dy = ref_x[k + 1, 1] - q1y
    dn = math.sqrt(dx * dx + dy * dy)
    if dn < 1e-9:  # reference on the person's centre: push away from where we are
        dx = x0[0] - q1x
        dy = x0[1] - q1y
        dn = max(math.sqrt(dx * dx + dy * dy), 1e-9)
    ex = dx / dn
    ey = dy / dn
    rhs = rad + ex * q1x + ey * q1y
    if k == 0:
        h0 = (
            math.sqrt((x0[0] - ped_traj[i, 0, 0]) ** 2 + (x0[1] - ped_traj[i, 0, 1]) ** 2)
            - ped_radius[i, 0]
        )
        rhs += one_m_g * h0
    else:
        q0x = ped_traj[i, k, 0]
        q0y = ped_traj[i, k, 1]
        gx = ref_x[k, 0] - q0x
        gy = ref_x[k, 1] - q0y
        gn = math.sqrt(gx * gx + gy * gy)
        if gn < 1e-9:
            gx, gy, gn = ex, ey, 1.0
        nqx = gx / gn
        nqy = gy / gn
        fx = -one_m_g * nqx
        fy = -one_m_g * nqy
        rhs -= one_m_g * (ped_radius[i, k] + nqx * q0x + nqy * q0y)
    return ex, ey, fx, fy, rhs


@njit(cache=True, inline="always")
def _fill_inequalities(h, n_slots, x0, ref_x, ped_traj, ped_radius, lim, dt, gamma, g_rows,
                       g_cols, g_vals, h_l, h_u):  # fmt: skip
    """G z within [h_l, h_u]: the acceleration rows, then the DTCBF rows of every pedestrian
    slot (an unused slot's rows are trivially true). Returns (nnz G, rows G)."""
    n = ped_traj.shape[0]
    dv = lim[3] * dt
    kg = 0
    row = 0
    for k in range(1, h):
        kg = _put(g_rows, g_cols, g_vals, kg, row, 5 * (k - 1), -1.0)
        kg = _put(g_rows, g_cols, g_vals, kg, row, 5 * k, 1.0)
        h_l[row] = -dv
        h_u[row] = dv
        row += 1
    one_m_g = 1.0 - gamma
    for i in range(n_slots):
        active = i < n
        for k in range(h):
            j_s = 5 * h + k
            # An unused slot's row reads s_k >= -1: always true, O(1) so it does not
            # distort PIQP's residual scaling, and finite because PIQP warns on
            # every solve about rows unbounded both ways.
            ex, ey, fx, fy, rhs = 0.0, 0.0, 0.0, 0.0, -1.0
            if active:
                ex, ey, fx, fy, rhs = _cbf_row(i, k, x0, ref_x, ped_traj, ped_radius, one_m_g)
            if k > 0:
                kg = _put(g_rows, g_cols, g_vals, kg, row, 5 * k - 3, fx)
                kg = _put(g_rows, g_cols, g_vals, kg, row, 5 * k - 2, fy)
            kg = _put(g_rows, g_cols, g_vals, kg, row, 5 * k + 2, ex)
            kg = _put(g_rows, g_cols, g_vals, kg, row, 5 * k + 3, ey)
            kg = _put(g_rows, g_cols, g_vals, kg, row, j_s, 1.0)
            h_l[row] = rhs
            h_u[row] = INF
            row += 1

    return kg, row


@njit(cache=True, inline="always")
def _fill_bounds(h, ref_x, u_prev, lim, dt, trust, x_l, x_u):
    """Input bounds, the first input's acceleration limit, and the heading trust region."""
    v_min, v_max, w_max, dv = lim[0], lim[1], lim[2], lim[3] * dt
    # The dynamics are linear in position but not in heading: outside a band
    # around the reference heading the linear model (and so every CBF row) is
    # fiction, and the SQP step can jump to a plan the robot cannot fly.
    for k in range(1, h + 1):
        x_l[5 * (k - 1) + 4] = ref_x[k, 2] - trust
        x_u[5 * (k - 1) + 4] = ref_x[k, 2] + trust
    for k in range(h):
        x_l[5 * k] = v_min
        x_u[5 * k] = v_max
        x_l[5 * k + 1] = -w_max
        x_u[5 * k + 1] = w_max
    x_l[0] = max(v_min, min(v_max, u_prev[0] - dv))
    x_u[0] = min(v_max, max(v_min, u_prev[0] + dv))


# The hot kernel (every SQP iteration of every MPC step), in four sections that write the QP's
# triplets in their fixed order: cost, dynamics, inequalities, bounds. The sections are inlined
# (inline="always"): as plain calls the fill took 12.0 us instead of 8.6 (h = 10, 20 slots);
# inlined 9.2. The accumulators go through _social_cost so the sums keep their order: the
# values are bit for bit those of the single function this replaced.
@njit(cache=True)
def fill_qp(
    h: int,
    n_slots: int,
    x0: np.ndarray,  # (3,) current state
    ref_x: np.ndarray,  # (h+1, 3) reference states (ref_x[0] == x0)
    ref_u: np.ndarray,  # (h, 2) reference inputs
    u_prev: np.ndarray,  # (2,) input applied last step
    target: np.ndarray,  # (h, 2) where x_{k+1} should be (the goal, or a foresight plan)
    w_target: np.ndarray,  # (h,) weight of |p_{k+1} - target_k|² (terminal weight included)
    ped_traj: np.ndarray,  # (n, h+1, 2) predicted positions, n <= n_slots, nearest first
    ped_radius: np.ndarray,  # (n, h+1) r_r + r_i + d_safety(c_i) (+ prediction margin) per step
    ped_coop: np.ndarray,  # (n,) P(cooperative)
    lim: np.ndarray,  # v_min, v_max, omega_max, accel_max
    w: np.ndarray,  # cost and CBF weights, see weights_vector()
    p_rows,
    p_cols,
    p_vals,
    c,
    a_rows,
    a_cols,
    a_vals,
    b,
    g_rows,
    g_cols,
    g_vals,
    h_l,
    h_u,
    x_l,
    x_u,
) -> np.ndarray:
    """Write the QP of one SQP iteration; returns the counts (nnz P, nnz A, nnz G, rows G)."""
    for i in range(6 * h):
        c[i] = 0.0
        x_l[i] = -INF
        x_u[i] = INF
    dt, gamma, trust = w[0], w[10], w[14]
    kp = _fill_cost(h, ref_x, u_prev, target, w_target, ped_traj, ped_coop, w, p_rows, p_cols,
                    p_vals, c, x_l, x_u)  # fmt: skip
    ka = _fill_dynamics(h, x0, ref_x, ref_u, dt, a_rows, a_cols, a_vals, b)
    kg, row = _fill_inequalities(h, n_slots, x0, ref_x, ped_traj, ped_radius, lim, dt, gamma,
                                 g_rows, g_cols, g_vals, h_l, h_u)  # fmt: skip
    _fill_bounds(h, ref_x, u_prev, lim, dt, trust, x_l, x_u)
    return np.array([kp, ka, kg, row])


def weights_vector(cfg: MpcConfig) -> np.ndarray:
    """The kernel's scalar weights; slots 1 and 2 are unused (target weights come per step)."""
    return np.array(
        [
            cfg.dt,
            0.0,
            0.0,
            cfg.r_v,
            cfg.r_omega,
            cfg.r_dv,
            cfg.r_domega,
            cfg.social_weight,
            cfg.sigma_coop,
            cfg.sigma_noncoop,
            cfg.gamma,
            cfg.slack_penalty,
            cfg.slack_quad,
            1e-6,
            cfg.heading_trust,
            cfg.slack_decay,
        ]
    )


def nnz_counts(h: int, n_slots: int) -> tuple[int, int, int, int]:
    """(nnz P, nnz A, nnz G, rows of G) for horizon h and n_slots pedestrian slots."""
    nnz_p = 2 * h + 2 * (h - 1) + 4 * h + h
    nnz_a = 8 + 13 * (h - 1)  # fill_qp: 8 entries for step 0, 13 for every later step
    nnz_g = 2 * (h - 1) + n_slots * (3 * h + 2 * (h - 1))
    rows_g = (h - 1) + n_slots * h
    return nnz_p, nnz_a, nnz_g, rows_g
