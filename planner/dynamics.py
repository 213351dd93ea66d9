"""Time integrator of the coverage dynamics P_i' = u_i (numba, fixed-step RK4 with drop events).

Every agent has a layer (0 air, 1 ground); each layer is partitioned on its own with the
same importance function, and each agent seeks the centroid of its cell with the
velocity-limited, deadbanded law of planner.control. The right-hand side is only piecewise
smooth (saturation, deadband, Voronoi topology changes), so a fixed-step RK4 at a small
step is used, with the drop (two-layer strategy) located inside the step where it happens:

- drop condition: the mean distance of the active air agents to their centroids is below
  `drop_tolerance`, or every air agent rests inside its deadband;
- when a step ends with the condition true, the crossing time is interpolated in that
  step (log-linearly in the distance, exact for the exponential final approach), the step
  is redone up to it, the drop happens there, and the rest of the step is integrated after
  it; the record gets one sample just before and one just after.

Steps where no agent moves (everyone inside the deadband) are skipped exactly: the
right-hand side does not depend on time, so nothing changes.

The numba cache of `integrate` embeds the kernels it calls from planner.integrals and
planner.control, and numba only checks this file's timestamp: planner/jit.py keys the
cache folder on a hash of the compiled planner sources, so an edit to those kernels rebuilds it.
"""

from __future__ import annotations

import numpy as np

from planner.control import seek_centroids_kernel
from planner.integrals import partition_kernel
from planner.jit import njit

AIR = 0
GROUND = 1
STEP_GROWTH = 1.25


@njit(cache=True)
def _layer_rhs(pos, active, layer, which, limits, gains, deadband, bounds, params,
               vel, goals, masses, losses):
    """Partition layer `which` among its active agents and write their velocities."""
    m = pos.shape[0]
    count = 0
    for i in range(m):
        if active[i] and layer[i] == which:
            count += 1
    if count == 0:
        return
    idx = np.empty(count, dtype=np.int64)
    k = 0
    for i in range(m):
        if active[i] and layer[i] == which:
            idx[k] = i
            k += 1
    sub = np.empty((count, 2))
    sub_limits = np.empty(count)
    sub_gains = np.empty(count)
    for k in range(count):
        sub[k, 0] = pos[idx[k], 0]
        sub[k, 1] = pos[idx[k], 1]
        sub_limits[k] = limits[idx[k]]
        sub_gains[k] = gains[idx[k]]
    cell_mass, centroids, cell_loss = partition_kernel(sub, bounds, params)
    u = seek_centroids_kernel(sub, centroids, sub_limits, sub_gains, deadband)
    for k in range(count):
        i = idx[k]
        vel[i, 0] = u[k, 0]
        vel[i, 1] = u[k, 1]
        goals[i, 0] = centroids[k, 0]
        goals[i, 1] = centroids[k, 1]
        masses[i] = cell_mass[k]
        losses[i] = cell_loss[k]


@njit(cache=True)
def _rhs(pos, active, layer, limits, gains, deadband, bounds, air_params, params,
         vel, goals, masses, losses):
    vel[:] = 0.0
    goals[:] = np.nan
    masses[:] = np.nan
    losses[:] = np.nan
    _layer_rhs(pos, active, layer, AIR, limits, gains, deadband, bounds, air_params,
               vel, goals, masses, losses)
    _layer_rhs(pos, active, layer, GROUND, limits, gains, deadband, bounds, params,
               vel, goals, masses, losses)


@njit(cache=True)
def _drop_gap(pos, active, layer, goals, vel, drop_tolerance):
    """Mean air-agent distance to centroid minus the tolerance (<= 0 means drop now).

    An air layer that has entirely come to rest in its deadband also counts as arrived, so a
    deadband wider than the tolerance cannot hold the drop back forever (-inf). +inf: no air
    agent.
    """
    total = 0.0
    count = 0
    resting = True
    for i in range(pos.shape[0]):
        if active[i] and layer[i] == AIR:
            dx = goals[i, 0] - pos[i, 0]
            dy = goals[i, 1] - pos[i, 1]
            total += np.sqrt(dx * dx + dy * dy)
            count += 1
            if vel[i, 0] != 0.0 or vel[i, 1] != 0.0:
                resting = False
    if count == 0:
        return np.inf
    if resting:
        return -np.inf
    return total / count - drop_tolerance


@njit(cache=True)
def _rk4_step(pos, h, active, layer, limits, gains, deadband, bounds, air_params, params,
              k1, out):
    """One RK4 step from `pos` (whose right-hand side k1 is given) into `out`."""
    m = pos.shape[0]
    goals = np.empty((m, 2))
    masses = np.empty(m)
    losses = np.empty(m)
    k2 = np.empty((m, 2))
    k3 = np.empty((m, 2))
    k4 = np.empty((m, 2))
    tmp = pos + 0.5 * h * k1
    _rhs(tmp, active, layer, limits, gains, deadband, bounds,
         air_params, params, k2, goals, masses, losses)
    tmp = pos + 0.5 * h * k2
    _rhs(tmp, active, layer, limits, gains, deadband, bounds,
         air_params, params, k3, goals, masses, losses)
    tmp = pos + h * k3
    _rhs(tmp, active, layer, limits, gains, deadband, bounds,
         air_params, params, k4, goals, masses, losses)
    out[:] = pos + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    # Clamp to Q: a saturated step aimed at a centroid on the boundary cannot leave it by more
    # than rounding, but the partition needs its generators inside.
    for i in range(m):
        out[i, 0] = min(max(out[i, 0], bounds[0]), bounds[1])
        out[i, 1] = min(max(out[i, 1], bounds[2]), bounds[3])


@njit(cache=True)
def _union_loss(pos, active, bounds, params):
    """H of every active agent in one partition (the 'drones sense too' loss)."""
    count = 0
    for i in range(pos.shape[0]):
        if active[i]:
            count += 1
    sub = np.empty((count, 2))
    k = 0
    for i in range(pos.shape[0]):
        if active[i]:
            sub[k] = pos[i]
            k += 1
    _, _, cell_loss = partition_kernel(sub, bounds, params)
    return cell_loss.sum()


@njit(cache=True)
def _apply_drop(pos, active, drop_from, drop_to):
    """Each drone's sensor appears where its drone is and joins; the drone leaves."""
    for k in range(drop_from.size):
        pos[drop_to[k]] = pos[drop_from[k]]
        active[drop_from[k]] = False
        active[drop_to[k]] = True


@njit(cache=True)
def _record(row, t, pos, active, layer, vel, goals, masses, losses, union, bounds, params,
            out_t, out_pos, out_goal, out_speed, out_active, out_mass, out_loss):
    m = pos.shape[0]
    out_t[row] = t
    total = 0.0
    for i in range(m):
        out_active[row, i] = active[i]
        if active[i]:
            out_pos[row, i] = pos[i]
            out_goal[row, i] = goals[i]
            out_speed[row, i] = np.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2)
            out_mass[row, i] = masses[i]
            if layer[i] == GROUND:
                total += losses[i]
        else:
            out_pos[row, i] = np.nan
            out_goal[row, i] = np.nan
            out_speed[row, i] = np.nan
            out_mass[row, i] = np.nan
    out_loss[row] = _union_loss(pos, active, bounds, params) if union else total


@njit(cache=True)
def integrate(pos0, active0, layer, limits, gains, deadband, bounds, params,
              t_final, sample_dt, max_step, first_step, drop_tolerance, drop_from, drop_to,
              union_loss):
    """Both layers under one importance (`params`): see integrate_layers."""
    return integrate_layers(pos0, active0, layer, limits, gains, deadband, bounds, params,
                            params, t_final, sample_dt, max_step, first_step, drop_tolerance,
                            drop_from, drop_to, union_loss)


@njit(cache=True)
def integrate_layers(pos0, active0, layer, limits, gains, deadband, bounds, air_params,
                     params, t_final, sample_dt, max_step, first_step, drop_tolerance,
                     drop_from, drop_to, union_loss):
    """The air layer covers `air_params`, the ground layer (and the loss) `params`.

    Integrate from t = 0 to t_final; sample every sample_dt (plus two rows at a drop).

    The step starts at `first_step` and grows by STEP_GROWTH per step up to max_step (the
    largest step that divides sample_dt): agents staged close together move apart on the
    time scale separation / speed, which the first steps must resolve.

    Agents with layer AIR and index in `drop_from` drop, all at once, into the agents
    `drop_to` (inactive until then, which appear at their drone's position). With
    `union_loss` the recorded loss is H of all active agents in one partition, else the sum
    of the ground layer's cell losses.

    Returns (rows, t, positions, goals, speeds, active, masses, loss_raw, drop_row) where
    only the first `rows` samples are filled and drop_row is the row just after the drop
    (-1: no drop).
    """
    m = pos0.shape[0]
    n_samples = int(np.round(t_final / sample_dt))
    n_sub = max(1, int(np.ceil(sample_dt / max_step - 1e-9)))
    h = sample_dt / n_sub
    cap = n_samples + 3
    out_t = np.empty(cap)
    out_pos = np.empty((cap, m, 2))
    out_goal = np.empty((cap, m, 2))
    out_speed = np.empty((cap, m))
    out_active = np.zeros((cap, m), dtype=np.bool_)
    out_mass = np.empty((cap, m))
    out_loss = np.empty(cap)

    pos = pos0.copy()
    active = active0.copy()
    vel = np.zeros((m, 2))
    goals = np.empty((m, 2))
    masses = np.empty(m)
    losses = np.empty(m)
    nxt = np.empty((m, 2))
    saved = np.empty((m, 2))
    h_grow = min(first_step, h)
    can_drop = drop_from.size > 0
    drop_row = -1
    row = 0

    _rhs(pos, active, layer, limits, gains, deadband, bounds,
         air_params, params, vel, goals, masses, losses)
    gap = _drop_gap(pos, active, layer, goals, vel, drop_tolerance) if can_drop else np.inf
    if can_drop and gap <= 0.0:  # already on the drop point at t = 0
        _record(row, 0.0, pos, active, layer, vel, goals, masses, losses, union_loss,
                bounds, params, out_t, out_pos, out_goal, out_speed, out_active, out_mass,
                out_loss)
        row += 1
        _apply_drop(pos, active, drop_from, drop_to)
        can_drop = False
        drop_row = row
        _rhs(pos, active, layer, limits, gains, deadband, bounds,
             air_params, params, vel, goals, masses,
             losses)

    for j in range(n_samples + 1):
        _record(row, j * sample_dt, pos, active, layer, vel, goals, masses, losses,
                union_loss, bounds, params, out_t, out_pos, out_goal, out_speed, out_active,
                out_mass, out_loss)
        row += 1
        if j == n_samples:
            break
        t_cur = j * sample_dt
        t_next = (j + 1) * sample_dt
        while t_cur < t_next - 1e-12 * sample_dt:
            moving = False
            for i in range(m):
                if vel[i, 0] != 0.0 or vel[i, 1] != 0.0:
                    moving = True
                    break
            if not moving:
                break  # nobody moves: the state is a fixed point of the dynamics
            h_use = min(h_grow, t_next - t_cur)
            if t_next - t_cur - h_use < 1e-6 * h:
                h_use = t_next - t_cur
            h_grow = min(h_grow * STEP_GROWTH, h)
            t0 = t_cur
            t_cur = t_next if h_use == t_next - t0 else t0 + h_use
            saved[:] = pos
            gap0 = gap
            _rk4_step(pos, h_use, active, layer, limits, gains, deadband, bounds,
                      air_params, params, vel,
                      nxt)
            pos[:] = nxt
            _rhs(pos, active, layer, limits, gains, deadband, bounds,
                 air_params, params, vel, goals,
                 masses, losses)
            if not can_drop:
                continue
            gap = _drop_gap(pos, active, layer, goals, vel, drop_tolerance)
            if gap > 0.0:
                continue
            # The drop falls inside this step: find it, redo the step up to it, drop there.
            frac = 1.0
            if np.isfinite(gap0) and np.isfinite(gap):
                d0 = gap0 + drop_tolerance
                d1 = gap + drop_tolerance
                if d1 > 0.0 and d0 > d1:
                    # The final approach is the exponential d0 exp(-K t): interpolate log d.
                    frac = np.log(d0 / drop_tolerance) / np.log(d0 / d1)
                else:
                    frac = gap0 / (gap0 - gap)
            h_star = frac * h_use
            pos[:] = saved
            _rhs(pos, active, layer, limits, gains, deadband, bounds,
                 air_params, params, vel, goals,
                 masses, losses)
            _rk4_step(pos, h_star, active, layer, limits, gains, deadband, bounds,
                      air_params, params,
                      vel, nxt)
            pos[:] = nxt
            _rhs(pos, active, layer, limits, gains, deadband, bounds,
                 air_params, params, vel, goals,
                 masses, losses)
            t_drop = t0 + h_star
            _record(row, t_drop, pos, active, layer, vel, goals, masses, losses, union_loss,
                    bounds, params, out_t, out_pos, out_goal, out_speed, out_active, out_mass,
                    out_loss)
            row += 1
            _apply_drop(pos, active, drop_from, drop_to)
            can_drop = False
            gap = np.inf
            _rhs(pos, active, layer, limits, gains, deadband, bounds,
                 air_params, params, vel, goals,
                 masses, losses)
            drop_row = row
            _record(row, t_drop, pos, active, layer, vel, goals, masses, losses, union_loss,
                    bounds, params, out_t, out_pos, out_goal, out_speed, out_active, out_mass,
                    out_loss)
            row += 1
            rest = h_use - h_star
            if rest > 1e-12:
                _rk4_step(pos, rest, active, layer, limits, gains, deadband, bounds,
                          air_params, params,
                          vel, nxt)
                pos[:] = nxt
                _rhs(pos, active, layer, limits, gains, deadband, bounds,
                     air_params, params, vel, goals,
                     masses, losses)
    return (row, out_t, out_pos, out_goal, out_speed, out_active, out_mass, out_loss,
            drop_row)
