"""The peer tool baseline: B computed by hj-reachability (Hamilton-Jacobi level sets on a grid),
as its authors intend: a ControlAndDisturbanceAffineDynamics, a backward reachable tube of a small
target ball around the origin, and the deflection limit as a static obstacle."""

import jax.numpy as jnp
import numpy as np


def _joint_dynamics(hj, damping):
    class ViscoElasticJoint(hj.ControlAndDisturbanceAffineDynamics):
        """Normalized eq. (8): v' = 2D (s - v) + p, p' = s - v, |s| <= 1 (no disturbance)."""

        def __init__(self):
            box = hj.sets.Box(jnp.array([-1.0]), jnp.array([1.0]))
            zero = hj.sets.Box(jnp.array([0.0]), jnp.array([0.0]))
            super().__init__("min", "max", box, zero)

        def open_loop_dynamics(self, state, time):
            v, p = state
            return jnp.array([-2.0 * damping * v + p, -v])

        def control_jacobian(self, state, time):
            return jnp.array([[2.0 * damping], [1.0]])

        def disturbance_jacobian(self, state, time):
            return jnp.zeros((2, 1))

    return ViscoElasticJoint()


def brakable_max_velocity(hj, sqrt_esl, damping, n_grid=201, horizon=8.0, v_half=3.0):
    """Max v over the grid points hj-reachability finds brakable within `horizon`."""
    domain = hj.sets.Box(np.array([-v_half, -1.2 * sqrt_esl]), np.array([v_half, 1.2 * sqrt_esl]))
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(domain, (n_grid, n_grid))
    x = grid.states
    radius = 2.0 * float(np.max(np.asarray(grid.spacings)))
    target = jnp.linalg.norm(x, axis=-1) - radius
    obstacle = jnp.abs(x[..., 1]) - sqrt_esl
    settings = hj.SolverSettings.with_accuracy(
        "very_high",
        hamiltonian_postprocessor=hj.solver.backwards_reachable_tube,
        value_postprocessor=hj.solver.static_obstacle(obstacle),
    )
    values = hj.solve(
        settings,
        _joint_dynamics(hj, damping),
        grid,
        jnp.array([0.0, -horizon]),
        jnp.maximum(target, obstacle),
        progress_bar=False,
    )
    inside = np.asarray(values[-1]) <= 0
    return float(np.asarray(x[..., 0])[inside].max())
