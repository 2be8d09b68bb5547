# servo-design run config: industrial position axis (the README's main job).
#
# A 63/36 x 500 mm differential cylinder driven by a 40 l/min servo valve at
# 210 bar, moving a 500 kg slide. Quantities carry units ("63 mm", "40 l/min",
# "210 bar"); a plain number is read in SI. Every key is listed in
# docs/config.md with its default and bounds. Validate with
#     servo-design check configs/industrial-63-36.yaml
# and run with
#     servo-design run configs/industrial-63-36.yaml
#
# Sources of the values:
# - cylinder: bore 63 mm with rod 36 mm is a standard pairing of the ISO 3320
#   bore/rod series used by ISO 6020-2 mill-type cylinders; 500 mm stroke and
#   0.2 l dead volume per chamber (ports, cushions, manifold bores) are
#   assumptions of this example.
# - valve: rated flow 40 l/min at 35 bar per land (70 bar valve drop), the way
#   servo-valve catalogues rate their flow sizes; 80 Hz at -90 deg and damping
#   0.7 are typical of a two-stage servo valve of this size (assumed values;
#   use your valve's data sheet).
# - fluid: ISO VG 46 (ISO 3448: 46 mm^2/s at 40 degC), bulk modulus after Lee
#   (1977), thesis eq. 3.1.12 (a1 = 0.5, a2 = 90, a3 = 3, E_max = 18000 bar).
# - valve centre: servo valves leak at the centre (catalogues state a quiescent
#   flow of the order of 1 % of rated flow); 0.5 % underlap gives about that here
#   and makes the pressure-level mode at rest stable instead of a pure integrator.
# - measured: servo axes carry pressure transducers on A and B besides the position
#   sensor; the PID uses them for dynamic pressure feedback (damping), LQI and
#   pole placement feed them back directly and observe only v_p, x_v, v_v.
# - specs: omega_h is 32..46 Hz with zeta_h ~ 0.01 over the envelope. An x_p-only
#   loop is limited to K_v < 2 zeta_h omega_h (about 0.6 Hz bandwidth); with the
#   pressure transducers the damping is added by feedback, and a closed-loop
#   bandwidth of about a tenth of the lowest omega_h (3 Hz) with PM 60 deg,
#   GM 6 dB, Ms 2, 5 % overshoot and 0.3 s settling is what an engineer would ask
#   of this axis. The PID (PI + pressure feedback) designed robust over
#   design.robustness (default box: E' -+30 %, mass -+20 %, valve frequency -+20 %)
#   reaches 1.6-3.4 Hz and does not meet these specs at any point: the report
#   says where and by how much (kept as asked, not relaxed to what passes).
#   Reference shaping would not rescue the 0.3 s: even an ideal two-degree-of-
#   freedom path (the step of the same loop without its integral, no overshoot)
#   settles in 0.29-0.45 s at these gains, above 0.3 s at 14 of the 15 points
#   (continuous linear models).
# - friction: Stribeck parameters of the order measured on industrial
#   cylinders with standard seals (assumption; identify them on the machine).

name: industrial-63-36
description: >-
  Industrial position axis: 63/36 x 500 mm differential cylinder, 40 l/min
  servo valve at 35 bar per land, 210 bar supply, 500 kg slide.

fluid:
  oil: ISO VG 46            # fills density, viscosity and E_max from components.OILS
  temperature: 40 degC
  bulk_modulus:
    model: lee              # constant | lee | hoffmann | eggerth | air

supply:
  pressure: 210 bar         # pressure-compensated pump with accumulator: constant p_s
  tank_pressure: 1 bar

valve:
  rated_flow: 40 l/min      # per land at full command
  rated_pressure_drop: 35 bar   # per land (70 bar across the valve)
  natural_frequency: 80 Hz  # frequency of 90 deg phase lag
  damping: 0.7
  lap: -0.5 %               # slight underlap: the centre leakage of a real servo spool
  hysteresis: 0 %

cylinder:
  type: differential        # single rod: alpha = A_B / A_A = 0.67
  bore: 63 mm
  rod: 36 mm
  stroke: 500 mm
  dead_volume_a: 0.2 l      # at the retracted end, without the lines
  dead_volume_b: 0.2 l
  internal_leakage: 0 l/min/bar

lines:                      # valve on a subplate next to the cylinder
  a: {length: 0.5 m, diameter: 10 mm}
  b: {length: 0.5 m, diameter: 10 mm}

load:
  mass: 500 kg              # slide and tool; piston and rod included
  force: 0 N                # constant external force (positive opposes extension)

friction:
  viscous: 2000 N*s/m
  coulomb: 300 N
  static: 200 N             # break-away force = coulomb + static = 500 N
  stribeck_velocity: 10 mm/s

operating_grid:             # positions from the fully retracted end
  positions: {start: 50 mm, stop: 450 mm, num: 5}
  load_pressures: {start: -50 bar, stop: 100 bar, num: 3}

design:
  loop: position
  measured: [x_p, p_A, p_B]
  sample_time: 1 ms
  # lqi and state_feedback are left out: on this axis neither meets the whole verdict at 85 % of
  # the grid points (linear steps, and the nonlinear 5 mm step judged over 0.9 s). LQI's error
  # form overshoots on the nonlinear plant (up to 14 %) or settles late (slow integral), and its
  # static pressure feedback lets a 5 kN load step drift by 1-3 mm; pole placement in the error
  # form overshoots by 15-120 %. Add them back to compare: [pid, lqi, state_feedback]
  controllers: [pid]
  specs:
    phase_margin: 60 deg
    gain_margin: 6 dB
    bandwidth: 3 Hz
    overshoot: 5 %
    settling_time: 0.3 s

verification:               # on the nonlinear plant at every grid point
  scenarios:
    - {type: step, size: 5 mm}
    - {type: load_step, force: 5 kN}

report:
  formats: [html, pdf]
  detail_points: corners    # all | corners | none | list of [i, j]
