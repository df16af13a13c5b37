"""The DWA step as it was before it was made faster (companion/planning/dwa.py at commit
3b62ea4: the whole window evaluated at once), kept as the oracle of tests/test_planning_dwa.py
(the faster step must choose the same command in every situation) and as the "before" of
benchmarks/bench_planning.py. It reads nothing of the new `Dwa` but its field, geometry and
settings, so that the new step's internals can change freely."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.planning.curves import wrap
from companion.planning.dwa import Dwa, DwaState, GuidePath, NavigationFunction
from companion.planning.vehicle import steer_kinematics, wheel_speed_ratio

FloatArray = NDArray[np.float64]


def _dense_middle(n: int) -> FloatArray:
    if n == 1:
        return np.zeros(1)
    f = np.linspace(-1.0, 1.0, n)
    return np.asarray(np.sign(f) * f * f, float)


class ReferenceStep:
    """`step` of the old Dwa, on the same field, geometry and settings as `dwa`."""

    def __init__(self, dwa: Dwa) -> None:
        self.field, self.g, self.s = dwa.field, dwa.g, dwa.s
        s, geometry, field_ = self.s, self.g, self.field
        self._tk = s.rollout_dt_s * np.arange(1, s.horizon_steps + 1)
        self._check = np.arange(s.check_every - 1, s.horizon_steps, s.check_every)
        if self._check[-1] != s.horizon_steps - 1:
            self._check = np.append(self._check, s.horizon_steps - 1)
        self._tk_check = self._tk[self._check][None, :]
        self._tk_check32 = self._tk_check.astype(np.float32)
        need = geometry.disc_radius_m + s.margin_m + field_.slack_m
        self._free_flat = np.append(field_.field.reshape(-1) >= need, False)
        self._free_flat0 = np.append(field_.field.reshape(-1) >= need - s.margin_m, False)
        self._offsets = geometry.disc_offsets_m()
        self._centre_disc = int(np.argmin(np.abs(self._offsets)))
        self._field_flat = field_.field.reshape(-1)
        iu, i_f, ir = np.meshgrid(np.arange(s.n_speed), np.arange(s.n_front),
                                  np.arange(s.n_rear), indexing="ij")
        self._iu, self._if, self._ir = iu.reshape(-1), i_f.reshape(-1), ir.reshape(-1)
        self._fu = np.linspace(0.0, 1.0, s.n_speed)
        self._ff = _dense_middle(s.n_front)
        self._fr = _dense_middle(s.n_rear)

    def __call__(self, st: DwaState, path: GuidePath, s_proj: float, stop_at_end: bool,
                 unchecked_from_m: float | None = None, nav: NavigationFunction | None = None,
                 blocked: FloatArray | None = None, alpha: float | None = None
                 ) -> tuple[float, float, float] | None:
        """The old step; `alpha` (the clearance reward's weight, None: the settings') is the
        one parameter added since."""
        s, g = self.s, self.g
        T = s.period_s
        dmax, rate = g.max_steer_rad, g.max_steer_rate_rad_s * T
        direction = path.direction
        vmax = s.speed_m_s if direction > 0 else s.reverse_speed_m_s
        remaining = max(path.length_m - s_proj, 0.0)
        v_ref = vmax
        if stop_at_end:
            v_ref = min(vmax, math.sqrt(2.0 * s.accel_m_s2 * remaining))
        lo, hi = (0.0, vmax) if direction > 0 else (-vmax, 0.0)
        u0, u1 = max(st.u - s.accel_m_s2 * T, lo), min(st.u + s.accel_m_s2 * T, hi)
        if u1 < u0:
            u0 = u1 = st.u - math.copysign(min(abs(st.u), s.accel_m_s2 * T), st.u)
        U = (u0 + (u1 - u0) * self._fu)[self._iu]
        DF = np.clip(st.delta_front + rate * self._ff, -dmax, dmax)[self._if]
        DR = np.clip(st.delta_rear + rate * self._fr, -dmax, dmax)[self._ir]
        tf, tr = np.tan(DF), np.tan(DR)
        w1, _kappa1, beta = steer_kinematics(tf, tr, g)
        ok = np.abs(U) * wheel_speed_ratio(tf, tr, g) <= g.max_speed_m_s + 1e-9
        r1 = (tf - tr) / g.wheelbase_m
        r = U * r1
        r = (r + np.where(r < 0, -1e-6, 1e-6))[:, None]
        r32 = r.astype(np.float32)
        u = U[:, None].astype(np.float32)
        w = (U * w1)[:, None].astype(np.float32)
        t = self._tk_check32
        h = np.float32(st.theta) + r32 * t
        c0, s0 = np.float32(math.cos(st.theta)), np.float32(math.sin(st.theta))
        ch, sh = np.cos(h), np.sin(h)
        x = st.x + ((u * (sh - s0) + w * (ch - c0)) / r32).astype(np.float64)
        y = st.y + ((u * (c0 - ch) + w * (sh - s0)) / r32).astype(np.float64)
        V = np.abs(U) / np.cos(beta)
        prog = s_proj + V[:, None] * self._tk_check
        ok_kin = ok
        f = self.field
        inv = 1.0 / f.resolution_m
        offs = self._offsets[:, None, None]
        col = ((x[None] + offs * ch[None]) * inv).astype(np.intp)
        row = ((-(y[None] + offs * sh[None])) * inv).astype(np.intp)
        np.clip(col, 0, f.width - 1, out=col)
        np.clip(row, 0, f.height - 1, out=row)
        cells = row * f.width + col
        for table in (self._free_flat, self._free_flat0):
            free = table[cells].all(axis=0)
            if not stop_at_end:
                limit = path.length_m if unchecked_from_m is None else unchecked_from_m
                free |= prog > limit + 0.2
            ok = ok_kin & free.all(axis=1)
            if ok.any():
                break
        else:
            return None
        px, py = path.xy_at(prog, extend=not stop_at_end)
        pth_end = np.interp(prog[:, -1], path.s, path.theta_unwrapped)
        err = np.minimum((x - px) ** 2 + (y - py) ** 2, s.track_cap_m ** 2)
        w_head, beta_goal = s.w_heading, s.beta
        if nav is not None and blocked is not None:
            err = err * (np.interp(prog, path.s, blocked) < 0.5)
            d_goal = nav(x[:, -1], y[:, -1])
            w_head, beta_goal = 0.0, s.nav_beta
        else:
            gx, gy, _ = path.at(np.array([s_proj + s.lookahead_m]), extend=not stop_at_end)
            d_goal = np.hypot(x[:, -1] - gx[0], y[:, -1] - gy[0])
        e_track = err.mean(axis=1)
        e_head = np.abs(wrap(h[:, -1] - pth_end))
        clear = self._field_flat[cells[self._centre_disc]].min(axis=1) - g.disc_radius_m
        smooth = ((DF - st.delta_front) ** 2 + (DR - st.delta_rear) ** 2) / (rate * rate)
        J = (beta_goal * d_goal - (s.alpha if alpha is None else alpha)
             * np.minimum(clear, s.clearance_cap_m)
             + s.w_track * e_track + w_head * e_head + s.w_smooth * smooth
             + s.w_crab * np.abs(beta) + s.w_speed * ((V - v_ref) / vmax) ** 2)
        J = np.where(ok, J, np.inf)
        b = int(np.argmin(J))
        return float(U[b]), float(DF[b]), float(DR[b])
