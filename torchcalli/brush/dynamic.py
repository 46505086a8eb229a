"""The dynamic brush of the paper (section IV-B, eqs. (1)-(9)), batched over problems.

State (x, y, z, w, d, o, theta) per sample, mm and rad. The handle P = (x, y, z)
follows the commanded points (paper eqs. (3)-(5)). Width and drag relax towards
the calibrated Width(z), Drag(z) with inertia K (eqs. (6), (7)). The brush's root
is held by friction (eq. (8)): it stays where it was until the handle is farther
than Offset(z) from it, then it is pulled along at distance Offset(z); theta
turns to the line from the root to the handle (eq. (9)). Equation numbers are
those of the paper's source (eq. (1) the root point, eqs. (3)-(9) the update).

Conventions (paper frame, x right, y down): V(theta) = (cos theta, sin theta)
points from the root towards the handle, and the root is
``Root = P - o V(theta)`` (paper eq. (1)). eq. (9) as printed,
V^-1(Root - P), would contradict eq. (1) by a sign; we keep eq. (1), so theta
follows the motion and the mark trails the handle. The mark (paper Fig. 3, the
authors' code) has its flat end of width w at the root and narrows along the
parabola x = d (1 - (2 s / w)^2) (their a = d / (w/2)^2) to a tip at distance d
from the root, on the side away from the handle: Footprint direction = -V(theta).
The authors' code stores the angle of -V with y up, in degrees: 180 - theta 180 / pi
(mod 360).

Friction point (config ``root_ratio`` = r): the point that friction holds is
F = P - (o + r d) V. r = 0 is eq. (1)'s root (the default). The authors' code
held r = 0.333 (centerRootRatio); in its stay-put branch it set o = |P - F|, which
moves F by r d each step and jumps at the snap; here the stay-put offset is the
one that keeps F in place, o = |P - F| - r d, so the rule stays continuous.

Lifted (z <= 0): Width = Drag = Offset = 0, so the equations relax w and d to 0
and bring the root under the handle, and the mark is empty. The authors' code
instead froze the state while lifted and reset w = d = o = 0 after every stroke.
"""

from __future__ import annotations

import torch
import torch.autograd.forward_ad as fwAD
from torch import Tensor

from torchcalli.brush.config import DynamicBrushConfig
from torchcalli.brush.simple import (
    STATE_SIZE,
    check_init_state,
    check_points,
    dipped_state,
    first_motion_index,
)
from torchcalli.errors import TorchcalliError
from torchcalli.footprint import TEARDROP, Footprint

__all__ = ["DynamicBrush", "teardrop_footprint"]

#: Samples per matmul of the width and drag relaxation (:meth:`DynamicBrush._relax`):
#: its (C, C) matrix is 0.5 MB in float64, and the optimiser's strokes fit one block.
RELAX_BLOCK = 256


def _polyval(coeffs: tuple[float, ...], z: Tensor) -> Tensor:
    """Horner evaluation, highest power first."""
    out = torch.full_like(z, coeffs[0])
    for c in coeffs[1:]:
        out = out * z + c
    return out


def _slope(coeffs: tuple[float, ...], z: Tensor) -> Tensor:
    """The polynomial's derivative at z (Horner, highest power first)."""
    n = len(coeffs) - 1
    return _polyval(tuple(c * (n - i) for i, c in enumerate(coeffs[:-1])) or (0.0,), z)


def _angle_tangent(v: Tensor, dv: Tensor) -> Tensor:
    """d atan2(v_y, v_x) along dv; v (..., 2), dv (T, ..., 2)."""
    return (v[..., 0] * dv[..., 1] - v[..., 1] * dv[..., 0]) / (v * v).sum(-1)


def teardrop_footprint(states: Tensor) -> Footprint:
    """The marks of a run of brush states (paper eq. (1), Fig. 3).

    Args:
        states: (B, M, 7) (x, y, z, w, d, o, theta) mm/rad.
    Returns:
        Footprint "teardrop": root (B, M, 2) mm = P - o V(theta), direction
        (B, M, 2) = -V(theta) (root towards the tip), width (B, M) mm = w and
        length (B, M) mm = d, both 0 where the brush is lifted (z <= 0).
    """
    if not isinstance(states, Tensor) or states.ndim != 3 or states.shape[-1] != STATE_SIZE:
        shape = tuple(states.shape) if isinstance(states, Tensor) else type(states)
        raise TorchcalliError(f"states must have shape (B, M, 7), got {shape}")
    xy, z = states[..., :2], states[..., 2]
    w, d, o, theta = states[..., 3], states[..., 4], states[..., 5], states[..., 6]
    v = torch.stack((torch.cos(theta), torch.sin(theta)), dim=-1)  # (B, M, 2)
    root = xy - o[..., None] * v
    touching = z > 0  # the authors' code draws nothing for z <= 0
    zero = torch.zeros_like(w)
    return Footprint(
        shape=TEARDROP,
        root=root,
        direction=-v,
        width=torch.where(touching, w, zero),
        length=torch.where(touching, d, zero),
    )


def _broadcast(*shapes: tuple[int, ...]) -> tuple[int, ...]:
    """The broadcast of ``shapes`` (expand checks that they agree): torch.broadcast_shapes
    without its first call's import of torch._refs and sympy, half a second a process."""
    n = max(map(len, shapes))
    padded = [(1,) * (n - len(s)) + tuple(s) for s in shapes]
    return tuple(next((d for d in dims if d != 1), 1) for dims in zip(*padded, strict=True))


class DynamicBrush:
    """The paper's dynamic virtual brush with calibrated Width, Drag and Offset.

    Width(z), Drag(z), Offset(z) are the config's polynomials clamped at 0 (relu)
    and 0 for z <= 0, so a lifted brush paints nothing and no size turns
    negative; Offset is evaluated at min(z, offset_z_max) and scaled by
    offset_scale.
    """

    kind = "dynamic"

    def __init__(self, config: DynamicBrushConfig | None = None) -> None:
        config = DynamicBrushConfig() if config is None else config
        config.check()
        self.width_coeffs = tuple(float(c) for c in config.width)
        self.drag_coeffs = tuple(float(c) for c in config.drag)
        self.offset_coeffs = tuple(float(c) for c in config.offset)
        self.offset_scale = float(config.offset_scale)
        self.offset_z_max = float(config.offset_z_max)
        self.inertia_width = float(config.inertia_width)
        self.inertia_drag = float(config.inertia_drag)
        self.root_ratio = float(config.root_ratio)
        self.direction_eps = float(config.direction_eps)
        self.initial_direction_mm = float(config.initial_direction_mm)

    # -- calibrated functions of z (paper section IV-B, System Identification) -------------

    def width(self, z: Tensor) -> Tensor:
        """Width(z), any shape: z mm -> mm, 0 for z <= 0."""
        f = torch.relu(_polyval(self.width_coeffs, z))
        return torch.where(z > 0, f, torch.zeros_like(f))

    def drag(self, z: Tensor) -> Tensor:
        """Drag(z), any shape: z mm -> mm, 0 for z <= 0."""
        f = torch.relu(_polyval(self.drag_coeffs, z))
        return torch.where(z > 0, f, torch.zeros_like(f))

    def offset(self, z: Tensor) -> Tensor:
        """Offset(z) times offset_scale, any shape: z mm -> mm, 0 for z <= 0."""
        zc = torch.clamp(z, max=self.offset_z_max)
        f = self.offset_scale * torch.relu(_polyval(self.offset_coeffs, zc))
        return torch.where(z > 0, f, torch.zeros_like(f))

    # -- dynamics -----------------------------------------------------------------------------

    def initial_state(self, points: Tensor) -> Tensor:
        """Freshly dipped state (B, 7) of ``points`` (B, M, 3) mm: w = d = o = 0,
        theta along the first motion (paper section V-G)."""
        check_points(points)
        return dipped_state(points, self.initial_direction_mm)

    def _relax(self, target: Tensor, start: Tensor, k: float, block: int = RELAX_BLOCK) -> Tensor:
        """Paper eqs. (6), (7) in closed form: s_i = k s_{i-1} + (1 - k) target_i, s_0 = start.

        The recurrence is linear and independent of the friction, so a block of C
        samples is one matmul with L_pq = (1 - k) k^(p-q) (q <= p) plus the carry
        k^(p+1) of the value before the block, instead of a loop over samples. Blocks
        of ``block`` samples keep memory linear in M (one (M, M) matrix was 320 GB at
        M = 200,000); a stroke of at most ``block`` + 1 samples is one block.

        Args:
            target: (B, M) mm, Width(z) or Drag(z) at every sample.
            start: (B,) mm, the value at sample 0.
        Returns:
            (B, M) mm.
        """
        m = target.shape[1]
        c = max(min(block, m - 1), 1)
        i = torch.arange(c, device=target.device)
        lag = i[:, None] - i[None, :]  # (C, C)
        powers = torch.full((c, c), k, dtype=target.dtype, device=target.device).pow(
            lag.clamp(min=0)
        )
        lower = torch.where(lag >= 0, (1.0 - k) * powers, torch.zeros_like(powers))
        carry = torch.full((c,), k, dtype=target.dtype, device=target.device).pow(i + 1)
        runs, s = [start[:, None]], start
        for a in range(1, m, c):  # samples a .. a + n - 1 from s = s_(a-1)
            n = min(c, m - a)
            run = target[:, a : a + n] @ lower[:n, :n].T + s[:, None] * carry[:n]
            runs.append(run)
            s = run[:, -1]
        return torch.cat(runs, dim=1)

    def step(self, state: Tensor, point: Tensor) -> Tensor:
        """Advance the brush by one commanded point (paper eqs. (3)-(9)).

        Args:
            state: (B, 7) (x, y, z, w, d, o, theta) mm/rad.
            point: (B, 3) mm, the next handle position.
        Returns:
            (B, 7) the next state.
        """
        if not isinstance(point, Tensor) or point.ndim != 2 or point.shape[1] != 3:
            shape = tuple(point.shape) if isinstance(point, Tensor) else type(point)
            raise TorchcalliError(f"point must have shape (B, 3) mm, got {shape}")
        check_init_state(state, point[:, None, :])
        z1 = point[:, 2]
        kw, kd = self.inertia_width, self.inertia_drag
        w1 = kw * state[:, 3] + (1.0 - kw) * self.width(z1)
        d1 = kd * state[:, 4] + (1.0 - kd) * self.drag(z1)
        theta = state[:, 6]
        v = torch.stack((torch.cos(theta), torch.sin(theta)), dim=-1)
        offsets, directions = self.friction_run(
            torch.stack((state[:, :2], point[:, :2]), dim=1),
            torch.stack((state[:, 4], d1), dim=1),
            self.offset(z1)[:, None].expand(-1, 2),  # sample 0's Offset is not read
            state[:, 5],
            v,
        )
        o1, v1 = offsets[:, 1], directions[:, 0]
        theta1 = torch.atan2(v1[:, 1], v1[:, 0])
        return torch.stack((point[:, 0], point[:, 1], z1, w1, d1, o1, theta1), dim=-1)

    def rollout(self, points: Tensor, init_state: Tensor | None = None) -> Tensor:
        """Brush states along whole strokes.

        Args:
            points: (B, M, 3) mm commanded handle positions.
            init_state: (B, 7) or None (freshly dipped). Its x, y, z are replaced by
                the first point: the brush keeps its shape while carried in the air.
        Returns:
            (B, M, 7) states; states[:, 0] is the (carried or dipped) start.
        """
        check_points(points)
        if init_state is None:
            init_state = dipped_state(points, self.initial_direction_mm)
        else:
            check_init_state(init_state, points)
        xy, z = points[..., :2], points[..., 2]
        w = self._relax(self.width(z), init_state[:, 3], self.inertia_width)  # (B, M)
        d = self._relax(self.drag(z), init_state[:, 4], self.inertia_drag)
        off = self.offset(z)
        theta0 = init_state[:, 6]
        v = torch.stack((torch.cos(theta0), torch.sin(theta0)), dim=-1)
        run = (xy, d, off, init_state[:, 5], v)
        if any(fwAD.unpack_dual(t).tangent is not None for t in run):
            o_all, vs = _FrictionRun.apply(self, *run)  # forward mode: the hand-written jvp
        else:
            o_all, vs = self.friction_run(*run)
        theta = torch.cat((theta0[:, None], torch.atan2(vs[..., 1], vs[..., 0])), dim=1)
        return torch.stack((xy[..., 0], xy[..., 1], z, w, d, o_all, theta), dim=-1)

    def friction_run(
        self, xy: Tensor, d: Tensor, off: Tensor, o: Tensor, v: Tensor
    ) -> tuple[Tensor, Tensor]:
        """The time recurrence of eqs. (8), (9) over a stroke.

        Args:
            xy: (B, M, 2) mm handle, d: (B, M) mm drag, off: (B, M) mm Offset(z);
                o: (B,) mm offset and v: (B, 2) unit V(theta) at sample 0.
        Returns:
            offsets (B, M) mm (sample 0 is ``o``) and directions (B, M-1, 2), V(theta)
            at samples 1 to M-1.
        """
        return self._friction_loop(xy, d, off, o, v)[:2]

    def _friction_loop(self, xy, d, off, o, v, keep: bool = False) -> tuple[Tensor, ...]:
        """:meth:`friction_run`; with ``keep`` also each step's move u (B, M-1, 2), Offset'
        (B, M-1) and whether its anchor was long enough (B, M-1, 1), the values its
        branches were taken on."""
        r, eps = self.root_ratio, self.direction_eps
        # per step i: the held point of step i - 1 (eq. (1) when root_ratio = 0) is
        # xy_(i-1) - k v, k = o + r d_(i-1), so the handle's move from it is
        # u = (xy_i - xy_(i-1)) + k v; the slices are taken once, outside the loop
        moves = (xy[:, 1:] - xy[:, :-1]).unbind(1)
        rd, offs = (r * d).unbind(1), off.unbind(1)
        offsets, directions, kept = [o], [], []
        for i in range(1, xy.shape[1]):
            u = torch.addcmul(moves[i - 1], (o + rd[i - 1])[:, None], v)
            # eq. (9): the brush turns to the line from the held point to the handle,
            # anchored direction_eps behind it so that a still handle keeps its direction
            a = torch.add(u, v, alpha=eps)
            n2 = (a * a).sum(-1, keepdim=True)
            ok = n2 > (1e-3 * eps) ** 2
            v = torch.where(ok, a, v) * torch.where(ok, n2, 1.0).rsqrt()
            # eq. (8): o = min(Offset(z), Offset'), Offset' keeping the held point in place
            stay = (v * u).sum(-1) - rd[i]
            o = torch.relu(torch.minimum(offs[i], stay))
            offsets.append(o)
            directions.append(v)
            if keep:
                kept.append((u, stay, ok))
        out = (torch.stack(offsets, dim=1), torch.stack(directions, dim=1))
        if not keep:
            return out
        return out + tuple(torch.stack(t, dim=1) for t in zip(*kept, strict=True))

    def friction_run_jvp(
        self, primals: tuple[Tensor, ...], tangents: tuple[Tensor, ...]
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """:meth:`friction_run`'s outputs and their tangents, given its inputs' (same
        order; the tangents may carry leading batch dimensions of directions, (T, ...)).

        The outputs are :meth:`friction_run`'s (it computes them). The tangents are the
        derivative of its steps, one by one, as torch's forward mode takes it:
        ``where`` picks the tangent of its branch, ``minimum`` the smaller input's (the
        mean of both at a tie), ``relu`` passes it where its input > 0. Each step is
        linear in the tangents: with s = (do, dv), s_i = A_i s_(i-1) + c_i, where the
        3 x 3 A_i and the c_i (from the handle's, drag's and Offset's tangents) are
        read off the primal run for all steps at once; the loop is one small matmul a
        step (the same derivative op by op was ~50 ops a step, most of a Jacobian's
        time in the brush).
        """
        xy, d, off, o0, v0 = primals
        dxy, dd, doff, do0, dv0 = tangents
        r, eps = self.root_ratio, self.direction_eps
        offsets, directions, u, stay, ok = self._friction_loop(xy, d, off, o0, v0, keep=True)
        b, m = d.shape
        lead = _broadcast(  # the tangents' own leading dimensions
            dxy.shape[:-3], dd.shape[:-2], doff.shape[:-2], do0.shape[:-1], dv0.shape[:-2]
        )
        dxy, dd, doff = (t.expand(lead + t.shape[-n:]) for t, n in ((dxy, 3), (dd, 2), (doff, 2)))
        do0, dv0 = do0.expand(lead + (b,)), dv0.expand(lead + (b, 2))
        # step i = 1 .. M-1 as friction_run takes it, from step i-1's offset o and direction v
        o, v, v1 = offsets[:, :-1], torch.cat((v0[:, None], directions[:, :-1]), 1), directions
        k = o + r * d[:, :-1]
        a = u + eps * v
        n2 = (a * a).sum(-1)
        ok = ok[..., None]  # (B, M-1, 1, 1)
        inv = torch.rsqrt(torch.where(ok[..., 0, 0], n2, torch.ones_like(n2)))
        off1 = off[:, 1:]
        c_off = torch.where(off1 < stay, 1.0, torch.where(off1 > stay, 0.0, 0.5))
        passes = (torch.minimum(off1, stay) > 0).to(d.dtype)
        g_stay, g_off = passes * (1 - c_off), passes * c_off  # do_i = g_off doff + g_stay dstay
        # dv_i = Pd dv + Pv do + Pq q, q = dxy_i - dxy_(i-1) + r v dd_(i-1); where the
        # anchor is too short the direction is kept: dv_i = dv
        eye = torch.eye(2, dtype=d.dtype, device=d.device)
        proj = inv[..., None, None] * (eye - v1[..., :, None] * v1[..., None, :])
        pq = torch.where(ok, proj, 0.0)
        pv = (pq @ v[..., None])[..., 0]
        pd = torch.where(ok, (k + eps)[..., None, None] * proj, eye)
        # dstay = u . dv_i + v1 . (q + v do + k dv) - r dd_i
        ua = torch.zeros(b, m - 1, 3, 3, dtype=d.dtype, device=d.device)
        ua[..., 1:, 0], ua[..., 1:, 1:] = pv, pd
        ua[..., 0, 0] = g_stay * ((u * pv).sum(-1) + (v1 * v).sum(-1))
        ua[..., 0, 1:] = g_stay[..., None] * ((u[..., None, :] @ pd)[..., 0, :] + k[..., None] * v1)
        # the tangents as (B, M, 2 or 1, T): one column per direction of the lead
        cols = lambda t, n: t.reshape(-1, b, m, n).permute(1, 2, 3, 0)  # noqa: E731
        tq, tdd, tdoff = cols(dxy, 2), cols(dd, 1), cols(doff, 1)
        q = tq[:, 1:] - tq[:, :-1] + r * v[..., None] * tdd[:, :-1]
        cv = pq @ q  # (B, M-1, 2, T)
        co = (
            g_stay[..., None, None]
            * (
                (u[..., None] * cv).sum(-2, keepdim=True)
                + (v1[..., None] * q).sum(-2, keepdim=True)
                - r * tdd[:, 1:]
            )
            + g_off[..., None, None] * tdoff[:, 1:]
        )
        c = torch.cat((co, cv), dim=2)  # (B, M-1, 3, T)
        s = torch.cat((do0.reshape(-1, b, 1), dv0.reshape(-1, b, 2)), -1).permute(1, 2, 0)
        steps = []
        for i in range(m - 1):
            s = torch.baddbmm(c[:, i], ua[:, i], s)
            steps.append(s)
        out = torch.stack(steps, dim=1).permute(3, 0, 1, 2).reshape(lead + (b, m - 1, 3))
        d_offsets = torch.cat((do0[..., None], out[..., 0]), dim=-1)
        return offsets, directions, d_offsets, out[..., 1:]

    def footprint_tangents(
        self, points: Tensor, tangents: Tensor, init_state: Tensor | None = None
    ) -> tuple[Footprint, Footprint]:
        """The marks and their forward derivative along each of ``tangents``, by hand.

        The numbers of torch.func.jvp through :meth:`footprints` (tested against it),
        without forward mode's cost per op (in torch 2.13 a Python decomposition for
        every multiply and add, about 0.2 ms an op, most of a Jacobian's time).

        Args:
            points: (B, M, 3) mm commanded handle positions.
            tangents: (T, B, M, 3) directions in the points.
            init_state: (B, 7) or None (freshly dipped); held constant.
        Returns:
            the marks (as :meth:`footprints`) and their tangents, a Footprint whose
            fields carry the leading T.
        """
        check_points(points)
        xy, z = points[..., :2], points[..., 2]
        dxy, dz = tangents[..., :2], tangents[..., 2]
        if init_state is None:
            init_state = dipped_state(points, self.initial_direction_mm)
            idx = first_motion_index(points, self.initial_direction_mm)
            rows = torch.arange(points.shape[0], device=points.device)
            v_first = xy[rows, idx] - xy[:, 0]
            dtheta0 = _angle_tangent(v_first, dxy[:, rows, idx] - dxy[:, :, 0])
            dtheta0 = torch.where((v_first * v_first).sum(-1) > 0, dtheta0, 0.0)
        else:
            check_init_state(init_state, points)
            dtheta0 = tangents.new_zeros(tangents.shape[:2])

        def tangent(value: Tensor, coeffs, zc: Tensor, dzc: Tensor, scale: float = 1.0):
            # Width, Drag, Offset are relu'd polynomials, 0 when lifted: their slope
            # passes where the value is > 0
            return torch.where(value > 0, scale * _slope(coeffs, zc) * dzc, 0.0)

        def relax(target: Tensor, dtarget: Tensor, start: Tensor, k: float):
            flat = dtarget.flatten(0, 1)  # the recurrence is linear: tangents start at 0
            d_relaxed = self._relax(flat, flat.new_zeros(flat.shape[0]), k)
            return self._relax(target, start, k), d_relaxed.reshape(dtarget.shape)

        width, drag, off = self.width(z), self.drag(z), self.offset(z)
        w, dw = relax(
            width, tangent(width, self.width_coeffs, z, dz), init_state[:, 3], self.inertia_width
        )
        d, dd = relax(
            drag, tangent(drag, self.drag_coeffs, z, dz), init_state[:, 4], self.inertia_drag
        )
        zc = torch.clamp(z, max=self.offset_z_max)
        dzc = torch.where(z <= self.offset_z_max, dz, 0.0)
        doff = tangent(off, self.offset_coeffs, zc, dzc, self.offset_scale)
        theta0 = init_state[:, 6]
        v0 = torch.stack((torch.cos(theta0), torch.sin(theta0)), dim=-1)
        dv0 = torch.stack((-v0[:, 1], v0[:, 0]), dim=-1) * dtheta0[..., None]
        o0 = init_state[:, 5]
        primals = (xy, d, off, o0, v0)
        o, vs, do, dvs = self.friction_run_jvp(
            primals, (dxy, dd, doff, torch.zeros_like(dtheta0), dv0)
        )
        theta = torch.cat((theta0[:, None], torch.atan2(vs[..., 1], vs[..., 0])), dim=1)
        dtheta = torch.cat((dtheta0[..., None], _angle_tangent(vs, dvs)), dim=-1)
        fp = teardrop_footprint(torch.stack((xy[..., 0], xy[..., 1], z, w, d, o, theta), dim=-1))
        v = -fp.direction
        dv = torch.stack((-v[..., 1], v[..., 0]), dim=-1) * dtheta[..., None]
        touching = z > 0
        return fp, Footprint(
            shape=TEARDROP,
            root=dxy - do[..., None] * v - o[..., None] * dv,
            direction=-dv,
            width=torch.where(touching, dw, 0.0),
            length=torch.where(touching, dd, 0.0),
        )

    def footprints(
        self, points: Tensor, init_state: Tensor | None = None
    ) -> tuple[Footprint, Tensor]:
        """One teardrop mark per sample.

        Args:
            points: (B, M, 3) mm commanded handle positions (z <= 0 lifted).
            init_state: (B, 7) or None (freshly dipped); pass a previous stroke's
                ``states[:, -1]`` to write without dipping.
        Returns:
            Footprint (see :func:`teardrop_footprint`) with (B, M) fields and the
            states (B, M, 7) = (x, y, z, w, d, o, theta) mm/rad.
        """
        states = self.rollout(points, init_state)
        return teardrop_footprint(states), states


class _FrictionRun(torch.autograd.Function):
    """:meth:`DynamicBrush.friction_run` with its forward derivative written out.

    In torch 2.13 forward mode takes a Python decomposition for every multiply and
    add (about 0.2 ms an op against 2 us): through the loop's M steps that was
    most of :func:`~torchcalli.simulate.render_jacobian`. Used only on inputs that
    carry forward-mode tangents (torch.func's too: its vmap rule is generated);
    reverse mode runs the loop again under autograd.
    """

    generate_vmap_rule = True

    @staticmethod
    def forward(brush, xy, d, off, o, v):
        return brush.friction_run(xy, d, off, o, v)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.brush = inputs[0]
        ctx.save_for_forward(*inputs[1:])
        ctx.save_for_backward(*inputs[1:])

    @staticmethod
    def jvp(ctx, _, *tangents):
        primals = ctx.saved_tensors
        tangents = tuple(
            torch.zeros_like(p) if t is None else t for p, t in zip(primals, tangents, strict=True)
        )
        return ctx.brush.friction_run_jvp(primals, tangents)[2:]

    @staticmethod
    def backward(ctx, g_offsets, g_directions):
        inputs = [t.detach().requires_grad_() for t in ctx.saved_tensors]
        with torch.enable_grad():
            out = ctx.brush.friction_run(*inputs)
        grads = torch.autograd.grad(out, inputs, (g_offsets, g_directions), allow_unused=True)
        return (None, *grads)
