# servo-design run config: symmetric (double-rod) high-response actuator.
#
# A 40/28 x 200 mm double-rod cylinder with a small moving mass and a fast
# 10 l/min servo valve mounted on the cylinder (short lines): a test-rig or
# vibration actuator, where the hydraulic natural frequency is high and the
# valve dynamics matter. Validate with
#     servo-design check configs/symmetric-high-response.yaml
#
# Sources of the values:
# - cylinder: bore 40 mm, rod 28 mm are ISO 3320 series sizes; a double rod
#   gives equal areas (alpha = 1). Stroke, dead volumes: assumptions.
# - valve: preset "servo-10-hr" of servo_design.components.VALVES: 10 l/min at
#   35 bar per land, 90 deg phase lag at 250 Hz, damping 0.7, the class of a
#   small high-response servo valve (use your valve's data sheet).
# - fluid: ISO VG 32 (ISO 3448: 32 mm^2/s at 40 degC); constant effective bulk
#   modulus 1.4 GPa, a common design value for mineral oil with little air
#   (cf. Merritt 1967, Hydraulic Control Systems, sec. 2.6).
# - friction: low-friction seals (assumption).
# - measured and specs: pressure transducers on A and B; omega_h is
#   110..122 Hz, the spec 10 Hz bandwidth is about a tenth of it; PM 60 deg
#   (45 deg would not give the 5 % overshoot asked for).

name: symmetric-high-response
description: >-
  High-response double-rod actuator: 40/28 x 200 mm, 20 kg moving mass,
  10 l/min 250 Hz servo valve on the cylinder, 160 bar.

fluid:
  oil: ISO VG 32
  temperature: 40 degC
  bulk_modulus: {model: constant, value: 1.4 GPa}

supply:
  pressure: 160 bar
  tank_pressure: 1 bar

valve:
  preset: servo-10-hr       # fills rated flow, pressure drop, frequency, damping
  lap: 0 %

cylinder:
  type: symmetric           # double rod: A_A = A_B
  bore: 40 mm
  rod: 28 mm
  stroke: 200 mm
  dead_volume_a: 0.05 l
  dead_volume_b: 0.05 l

lines:                      # valve manifold-mounted on the cylinder
  a: {length: 0.1 m, diameter: 8 mm}
  b: {length: 0.1 m, diameter: 8 mm}

load:
  mass: 20 kg
  force: 0 N

friction:
  viscous: 500 N*s/m
  coulomb: 50 N
  static: 30 N
  stribeck_velocity: 5 mm/s

operating_grid:
  positions: {start: 20 mm, stop: 180 mm, num: 5}
  load_pressures: [-40 bar, 0 bar, 40 bar]

design:
  loop: position
  measured: [x_p, p_A, p_B]
  sample_time: 0.5 ms
  # lqi is left out: on this axis it meets the whole verdict at none of the 15 points. Its
  # closed-loop bandwidth is 2.0-2.1 Hz against the 10 Hz asked at every point (continuous and
  # sampled), and its phase margin falls to 53-54 deg at the robustness corner E' x 1.3, m x 0.8,
  # f_v x 0.8. Add it back to compare: [pid, lqi]
  # The PID (robust over design.robustness) meets the whole verdict at none of the 15 points:
  # robust, it reaches 8.4-9.5 Hz (spec 10 Hz) where its step keeps within 5 %, and where only
  # the strong integral is robust (#6, #8) it overshoots 16-19 %.
  controllers: [pid]
  specs:
    phase_margin: 60 deg
    gain_margin: 6 dB
    bandwidth: 10 Hz
    overshoot: 5 %

verification:
  scenarios:
    - {type: step, size: 2 mm}
    - {type: load_step, force: 1 kN}

report:
  formats: [html, pdf]
  detail_points: corners
