"""The built-in reference controller: trim corridors, linearisation, gain-scheduled LQR, schedulers.

Shared pieces live here (``linear``: Jacobians and LQR; ``cache``: gain tables on disk;
``setpoints``: time schedules); each vehicle's controller is its own module.
"""
