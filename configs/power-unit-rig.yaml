# servo-design run config: a test rig with its own power unit (supply pressure a state).
#
# The industrial 63/36 axis fed by a fixed pump of 30 l/min with a direct
# relief valve (cracking at 210 bar, 3 l/min per bar above it) and a 2 l
# bladder accumulator pre-charged to 140 bar, through 3 m of 16 mm hose to the
# valve. The supply pressure is a state: the pump cannot follow a fast move, the
# accumulator delivers the difference and p_S dips (shown beside each step in
# the report). The relief holds p = 210 bar + 30/3 bar = 220 bar with nothing
# drawn (`servo-design check` prints it). The 3 m hose is longer than
# c/(10 f_max) and is modelled distributed (3 segments).
#
# Sources of the values: pump and relief sizes are typical of a small servo power unit; the
# pre-charge of 2/3 of the working pressure is the usual rule for bladder
# accumulators (e.g. HYDAC bladder accumulator catalogue, p0 <= 0.9 p_min).

name: power-unit-rig
description: >-
  63/36 x 500 mm axis on its own power unit: 30 l/min fixed pump, relief valve
  at 210 bar, 2 l accumulator at 140 bar, 3 m supply hose.

fluid:
  oil: ISO VG 46
  temperature: 40 degC

supply:
  pressure: 210 bar               # the relief valve's setting (compensated pump: its setting)
  tank_pressure: 1 bar

power_unit:
  type: fixed_pump
  pump_flow: 30 l/min
  relief_pressure: 210 bar
  relief_gradient: 3 l/min/bar
  node_volume: 1 l                # pump outlet, filter, manifold
  accumulator_volume: 2 l
  accumulator_precharge: 140 bar
  polytropic_exponent: 1.4        # fast discharge: adiabatic nitrogen

valve:
  rated_flow: 40 l/min            # per land at full command
  rated_pressure_drop: 35 bar
  natural_frequency: 80 Hz        # frequency of 90 deg phase lag
  damping: 0.7
  lap: -0.5 %                     # slight underlap: centre leakage of a servo spool

cylinder:
  bore: 63 mm
  rod: 36 mm
  stroke: 500 mm
  dead_volume_a: 0.2 l
  dead_volume_b: 0.2 l

lines:
  a: {length: 0.5 m, diameter: 10 mm}
  b: {length: 0.5 m, diameter: 10 mm}
  p: {length: 3 m, diameter: 16 mm}     # longer than c/(10 f_max): distributed

load:
  mass: 500 kg                    # slide and tool

friction:
  viscous: 2000 N*s/m
  coulomb: 300 N
  static: 200 N

operating_grid:
  positions: {start: 100 mm, stop: 400 mm, num: 3}

design:
  loop: position
  measured: [x_p, p_A, p_B]
  sample_time: 1 ms
  # The PID (robust over design.robustness) meets the whole verdict at 2 of 3 points; at the
  # third it reaches 1.93 Hz (spec 2 Hz) and the nonlinear 30 mm step settles in 0.53 s (0.5 s).
  controllers: [pid]
  specs:
    phase_margin: 60 deg
    gain_margin: 6 dB
    bandwidth: 2 Hz
    overshoot: 5 %
    settling_time: 0.5 s

verification:
  scenarios:
    - {type: step, size: 5 mm}
    - {type: step, size: 30 mm, duration: 0.8 s}   # a fast move: the valve opens fully, p_S dips
