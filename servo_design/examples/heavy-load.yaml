# servo-design run config: heavy-load axis with a low hydraulic natural frequency.
#
# A 125/90 x 1000 mm differential cylinder moving a 10 t mass through a
# 100 l/min proportional valve with 2 m lines: large volumes and a large mass
# put the hydraulic natural frequency near 10 Hz, which caps the bandwidth a
# position loop can reach. Validate with
#     servo-design check configs/heavy-load.yaml
#
# Sources of the values:
# - cylinder: bore 125 mm, rod 90 mm are ISO 3320 series sizes (a common
#   pairing of ISO 6020-2 cylinders); 1000 mm stroke, 0.5 l dead volumes:
#   assumptions of this example.
# - valve: preset "prop-100" of servo_design.components.VALVES: 100 l/min at
#   35 bar per land, 90 deg at 40 Hz, damping 0.8: the class of a
#   high-response proportional valve with position feedback (use your valve's
#   data sheet).
# - fluid: ISO VG 46 at 50 degC, bulk modulus after Lee (1977), thesis eq.
#   3.1.12.
# - load and friction: press or lifting axis, assumptions.
# - measured and specs: pressure transducers on A and B (standard on such
#   axes); omega_h is only 10..16 Hz, so the spec is a modest 1 Hz
#   bandwidth (a tenth of the lowest omega_h) and 0.8 s settling.

name: heavy-load
description: >-
  Heavy-load axis: 125/90 x 1000 mm differential cylinder, 10 t moving mass,
  100 l/min proportional valve with 2 m lines, 250 bar.

fluid:
  oil: ISO VG 46
  temperature: 50 degC
  bulk_modulus: {model: lee}

supply:
  pressure: 250 bar
  tank_pressure: 2 bar

valve:
  preset: prop-100
  hysteresis: 0.1 %

cylinder:
  type: differential
  bore: 125 mm
  rod: 90 mm
  stroke: 1000 mm
  dead_volume_a: 0.5 l
  dead_volume_b: 0.5 l
  internal_leakage: 0 l/min/bar

lines:                      # valve on the power unit, 2 m away
  a: {length: 2 m, diameter: 20 mm}
  b: {length: 2 m, diameter: 20 mm}

load:
  mass: 10000 kg
  force: 20 kN              # dead weight of a vertical axis, opposing extension

friction:
  viscous: 20000 N*s/m
  coulomb: 2 kN
  static: 1 kN
  stribeck_velocity: 10 mm/s

operating_grid:
  positions: {start: 100 mm, stop: 900 mm, num: 5}
  load_forces: [0 kN, 20 kN, 60 kN]

design:
  loop: position
  measured: [x_p, p_A, p_B]
  sample_time: 2 ms
  # lqi is left out: it meets the whole verdict at 1 of 15 points (the nonlinear 10 mm step,
  # judged over 2.4 s, overshoots or settles late). Add it back to compare: [pid, lqi]
  # The PID (robust over design.robustness) meets the whole verdict at 12 of 15 points. At #1
  # and #7 (20 kN) the nonlinear 20 kN load step does not recover within 2.4 s: the weak
  # integral that keeps the 10 mm step within 5 % is too slow for it, the strong one
  # overshoots 20 %; at #2 (100 mm, 60 kN) the robust loop reaches 0.83 Hz (spec 1 Hz).
  controllers: [pid]
  specs:
    phase_margin: 60 deg
    gain_margin: 6 dB
    bandwidth: 1 Hz
    overshoot: 5 %
    settling_time: 0.8 s

verification:
  scenarios:
    - {type: step, size: 10 mm}
    - {type: load_step, force: 20 kN}

report:
  formats: [html, pdf]
  detail_points: corners
