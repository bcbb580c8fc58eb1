"""The engine layer: the Taichi DEM of cohesive discs in a periodic box (SI units).

* ``backend`` — Taichi initialisation (never at import); an arch without its device is an error.
* ``cost`` — the measured cost of a step per kernel and thread count; the ``auto`` kernel choice.
* ``persistent`` — the team of persistent threads of the persistent kernel, its barrier and guard.
* ``model`` — the static Model derived from a Config: mass, force-law constants, radii, dt.
* ``forces`` — the pair force laws (DLVO, normal and tangential contact), each a ``@ti.func``
  with a numpy twin.
* ``neighbor`` — the NeighborList: cell grid, half Verlet list, pair buffer, history transfer
  and skin test.
* ``controller`` — the stress servo law and its rate cap, the equilibrium criteria.
* ``simulation`` — the Simulation: particle state, the step kernels, the measurements.

Importing this package imports nothing (no Taichi): import the modules themselves.
"""
