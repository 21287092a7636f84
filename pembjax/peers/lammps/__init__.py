"""Run the pembjax 2D disk physics in LAMMPS (peer engine for cross-checks and throughput ratios).

numpy only (no JAX). The physics is the one of ``shared/peers/lammps/in.bench``: ``units si``,
``dimension 2``, ``atom_style sphere``, ``pair_style gran/hooke/history``, ``fix nve/sphere disc``,
``fix enforce2d``, ``fix wall/gran hooke/history`` planes, optional ``fix gravity``.

Conventions of the LAMMPS build this was written against (Debian ``lmp``, 29 Sep 2021 - Update 2),
read from its sources and checked by ``tests/test_peers_lammps.py`` where they are observable:

* **Mass in 2D.** The ``density`` column of a ``read_data`` Atoms section (atom_style sphere) is
  always turned into ``4/3 pi r^3 rho`` -- also with ``dimension 2``. The unit-thickness disk mass
  ``rho pi r^2`` is obtained with ``set group all density/disc rho`` after ``read_data`` (it computes
  ``MY_PI*r*r*rho``, left to right, bit-identical to ``np.pi * r * r * rho``). Moment of inertia from
  ``fix nve/sphere disc``: ``I = 0.5 m r^2``.
* **Velocity Verlet and which velocity the contact law sees.** Each step: ``v += dt/2 F/m``,
  ``x += dt v``, ``w += dt/2 T/I`` (initial_integrate), then forces at ``x(n+1)`` with the
  **half-step** velocities ``v(n+1/2)``, ``w(n+1/2)``, then ``v += dt/2 F/m``, ``w += dt/2 T/I``.
  Damping and the tangential-spring increment therefore use half-step velocities.
  The force evaluation in ``run``'s set-up (before step 1) uses ``x(0), v(0), w(0)`` and does **not**
  increment the shear history (``update->setupflag``); all histories start at zero for a fresh run.
* **gran/hooke/history pair (i, j), del = x_i - x_j, r = |del|, contact iff r^2 < (R_i + R_j)^2.**
  ``meff = m_i m_j / (m_i + m_j)``; normal: ``F_n = [kn (R_i+R_j - r) - meff gamma_n (v_ij . del)/r] del/r``
  (no clamping of attractive damping force in this build). Relative tangential velocity at the
  contact, lever arms = the full radii (not ``R - overlap/2``):
  ``vtr = vt - del x (R_i w_i + R_j w_j)/r``. History: ``s += vtr dt`` *then* ``s -= (s.del) del/r^2``,
  i.e. the old spring is **projected** onto the current tangent plane (its length is not preserved, no
  rotation); ``vtr`` is already tangential, so ``s_new = P(n_new) s_old + vtr dt``.
  ``F_t = -(kt s + meff gamma_t vtr)``; if ``|F_t| > mu |kn overlap - meff gamma_n v_n|`` (note: the
  Coulomb limit uses the *damped* normal force, absolute value) then
  ``s = (fn/fs)(s + meff gamma_t vtr/kt) - meff gamma_t vtr/kt`` and ``F_t *= fn/fs`` (if the history
  magnitude before projection was 0, F_t = 0). Torque on i: ``-R_i (del/r) x F_t``; on j:
  ``-R_j (del/r) x F_t``. ``gamma_t = NULL`` means ``gamma_t = gamma_n / 2``; ``dampflag = 0`` sets
  ``gamma_t = 0`` (tangential *viscous* damping off; it has nothing to do with the normal damping);
  ``kt = NULL`` means ``kt = 2/7 kn``. kn, kt are the **contact** stiffnesses [N/m] (no series
  combination of particle stiffnesses).
* **fix wall/gran hooke/history** uses the same formulas with ``meff = m_i`` (particle mass, wall
  infinitely heavy), ``del`` = signed distance vector wall -> centre, overlap ``R_i - |del|``, lever arm
  ``R_i``; contact iff ``|del|^2 <= R_i^2`` (inclusive, the pair test is strict). An ``xplane lo hi``
  fix lets each particle interact only with the *nearer* of its two planes. One fix is created per
  wall entry, so a disk in a corner feels both the x and the y wall. Same kn, kt, gamma, mu as the
  pair; history is not updated during set-up either.
* Atoms are re-sorted in memory every 1000 steps by default (``atom_modify sort``), which changes the
  order of force summation (ulp-level differences); ``atom_sort=False`` switches that off.
* This build has no OPENMP package: ``threads`` only sets ``OMP_NUM_THREADS``; runs are single-core.

The package: :mod:`~pembjax.peers.lammps.deck` (input checks, data file, input script),
:mod:`~pembjax.peers.lammps.parse` (dumps and log), :mod:`~pembjax.peers.lammps.run` (the binary,
:func:`run_lammps`) and :mod:`~pembjax.peers.lammps.benchmark` (:func:`benchmark_lammps`); their public
names are re-exported here (``from pembjax.peers import lammps as L; L.run_lammps(...)``).
"""

from __future__ import annotations

from pembjax.peers.lammps.benchmark import benchmark_lammps
from pembjax.peers.lammps.parse import read_dump
from pembjax.peers.lammps.run import LammpsResult, lammps_available, lammps_binary, run_lammps

__all__ = ["LammpsResult", "lammps_available", "lammps_binary", "run_lammps", "benchmark_lammps", "read_dump"]
