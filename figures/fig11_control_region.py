"""Fig. 11: the control region before and after the transformation, and the scaled boxes (2 DOF).

Left: the joint-velocity box Omega (33). Middle: its image Omega_Q = Q^-1(Omega) (34) in modal
inputs, a parallelogram, with the largest scaled box k u_max inside it (Algorithm 1, closed form;
``nbody.bounds``) and the balanced box for an example modal amplitude. Right: both boxes mapped
back, Q(B) inside Omega (the paper's Omega'). Example: a double-pendulum-like M (kg m^2),
K = 200 I Nm/rad, u_max = (1.5, 2.5) rad/s, so that Q is orthonormal up to 1/sqrt(200) and
det Q^-1 > 0 (a rotation, as in the paper's figure). Modal inputs are drawn in the orthonormal
coordinates U^T u [rad/s], U = sqrt(200) Q, where (35) applies; the K-orthonormal modal inputs
u_Q = Q^-1 u of the controller are sqrt(200) times these.
"""

import itertools

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from figures import common
from nbody.bounds import modal_input_bounds
from nbody.decouple import decouple, modal_frequencies

NAME = "fig11_control_region"
M = np.array([[2.2, 0.7], [0.7, 0.6]])
KAPPA = 200.0
U_MAX = np.array([1.5, 2.5])
AMPLITUDE = np.array([0.6, 1.0])  # example modal amplitudes for the balanced box (rad/s units)


def _box(c):
    """Closed outline of the box |x_j| <= c_j."""
    return np.array([[c[0], c[1]], [-c[0], c[1]], [-c[0], -c[1]], [c[0], -c[1]], [c[0], c[1]]])


def main(out_dir="figures"):
    Q, m_q = decouple(jnp.asarray(M), KAPPA * jnp.eye(2))
    Q = np.array(Q)
    if np.linalg.det(Q) < 0:  # choose eigenvector signs so that Q^-1 is a rotation
        Q[:, 1] = -Q[:, 1]
    U = np.sqrt(KAPPA) * Q  # orthonormal; the modal inputs of the plot are U^T u [rad/s]
    omega = np.asarray(modal_frequencies(m_q))
    b_paper = np.asarray(modal_input_bounds(jnp.asarray(U), jnp.asarray(U_MAX), "paper"))
    b_bal = np.asarray(
        modal_input_bounds(
            jnp.asarray(U),
            jnp.asarray(U_MAX),
            "balanced",
            amplitude=jnp.asarray(AMPLITUDE),
            omega=jnp.asarray(omega),
        )
    )
    omega_box = _box(U_MAX)
    omega_q = omega_box @ U  # rows: u^T U = (U^T u)^T

    fig, axes = plt.subplots(1, 3, figsize=(14.0, 4.8))
    ax0, ax1, ax2 = axes
    ax0.fill(*omega_box.T, color=common.R_FILL)
    ax0.plot(*omega_box.T, color=common.R_LINE, lw=1.5, label=r"$\Omega$: $|u_i| \leq u_{i,max}$")
    ax0.set_xlabel(r"$u_1 = \dot\theta_1$ [rad/s]")
    ax0.set_ylabel(r"$u_2 = \dot\theta_2$ [rad/s]")
    ax0.set_title(r"(a) joint space: $\Omega$ (33)")

    ax1.fill(*omega_q.T, color=common.R_FILL)
    ax1.plot(*omega_q.T, color=common.R_LINE, lw=1.5, label=r"$\Omega_Q = Q^{-1}(\Omega)$ (34)")
    k = b_paper[0] / U_MAX[0]
    ax1.plot(
        *_box(b_paper).T,
        color=common.B_LINE,
        lw=2.0,
        label=rf"paper box $k\,u_{{max}}$, k = {k:.3f} (Alg. 1)",
    )
    ax1.plot(*_box(b_bal).T, color="#2ca02c", lw=2.0, ls="--", label="balanced box (example)")
    verts = np.array(list(itertools.product((-1, 1), repeat=2)))
    ax1.plot(*(verts * b_paper).T, "o", color=common.B_LINE, ms=4)
    ax1.set_xlabel(rf"$u_{{Q,1}}$, fast mode ($\omega_1$ = {omega[0]:.1f} rad/s) [rad/s]")
    ax1.set_ylabel(rf"$u_{{Q,2}}$, slow mode ($\omega_2$ = {omega[1]:.1f} rad/s) [rad/s]")
    ax1.set_title(r"(b) decoupled space: $\Omega_Q$ (34), boxes")

    ax2.fill(*omega_box.T, color=common.R_FILL)
    ax2.plot(*omega_box.T, color=common.R_LINE, lw=1.5, label=r"$\Omega$")
    ax2.plot(
        *(_box(b_paper) @ U.T).T,
        color=common.B_LINE,
        lw=2.0,
        label=r"$\Omega' = Q(\Omega'_Q)$, paper box",
    )
    ax2.plot(*(_box(b_bal) @ U.T).T, color="#2ca02c", lw=2.0, ls="--", label="balanced box, mapped")
    ax2.set_xlabel(r"$u_1$ [rad/s]")
    ax2.set_ylabel(r"$u_2$ [rad/s]")
    ax2.set_title("(c) joint space: boxes mapped back")
    lim = 1.15 * max(np.abs(omega_q).max(), U_MAX.max())
    for ax in axes:
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        common.phase_axes(ax, normalized=False)
        ax.legend(loc="lower left", fontsize=7.5)
    fig.suptitle(
        f"Fig. 11 analog: M = {M.tolist()} kg m$^2$, K = {KAPPA:g} I Nm/rad, "
        f"$u_{{max}}$ = {U_MAX.tolist()} rad/s",
        fontsize=10,
    )
    return common.save(fig, out_dir, NAME)


if __name__ == "__main__":
    print(main())
