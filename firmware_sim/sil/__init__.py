"""The software-in-the-loop core: cffi build of a generated folder (``build``), the nonlinear plant
(``plant``), the scenarios as data (``scenarios`` + scenarios.toml), the closed loop with its OSQP
cross-check and metrics (``loop``) and the rotors' torque authority (``torque_authority``)."""
