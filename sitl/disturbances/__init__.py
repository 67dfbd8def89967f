"""Disturbances: what the environment does to the vehicle beyond its steady wind, generated outside
the pure derivatives and fed to them as inputs, seeded from the run's generator.

* :mod:`.turbulence`: Dryden turbulence (MIL-F-8785C / MIL-HDBK-1797 low-altitude scale lengths and
  intensities), discrete 1-cos gusts and a wind-shear profile: the air's velocity at a time and a
  height, the same realisation at every physics rate.
"""
