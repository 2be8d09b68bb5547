# servo-design run config: a force-controlled test cylinder (material-testing rig).
#
# A double-rod 63/45 x 100 mm cylinder presses on a specimen of 10 kN/mm
# stiffness; a load cell in the rod measures the force F_L = k_e (x_p - x_e)
# + c_e v_p. Loop type `force` closes the loop on the load cell (the thesis's
# force servo, 2.2.2.2). With only the load pressure measured (measured: [p_L]),
# the same loop regulates A_A p_L instead, and the force on the specimen is then
# off by the friction force (docs/model_extended.md, "Force servo").
#
# The operating grid is the force level: the specimen force is set by the
# piston position, 0.5 ... 2 mm into the specimen = 5 ... 20 kN.
# Sources of the values: the valve is a 10 l/min high-response servo valve (150 Hz); seal
# friction and specimen damping are assumptions.

name: force-test-cylinder
description: >-
  Force-controlled test cylinder: double-rod 63/45 x 100 mm cylinder pressing a
  10 kN/mm specimen, 10 l/min servo valve at 210 bar, load-cell feedback.

fluid:
  oil: ISO VG 46
  temperature: 40 degC

supply:
  pressure: 210 bar
  tank_pressure: 1 bar

valve:
  rated_flow: 10 l/min          # per land at full command
  rated_pressure_drop: 35 bar
  natural_frequency: 150 Hz     # frequency of 90 deg phase lag
  damping: 0.7
  lap: -0.5 %                   # slight underlap: centre leakage of a servo spool

cylinder:
  type: symmetric               # double rod: equal areas, alpha = 1
  bore: 63 mm
  rod: 45 mm
  stroke: 100 mm
  dead_volume_a: 0.05 l
  dead_volume_b: 0.05 l

lines:
  a: {length: 0.3 m, diameter: 8 mm}
  b: {length: 0.3 m, diameter: 8 mm}

load:
  mass: 20 kg                     # piston, rod, load cell and platen

friction:
  viscous: 500 N*s/m
  coulomb: 200 N
  static: 100 N

environment:
  stiffness: 10 kN/mm             # the specimen
  damping: 2000 N*s/m
  position: 49 mm                 # where the platen touches it

operating_grid:
  positions: [49.5 mm, 50 mm, 50.5 mm, 51 mm]   # F_L = 5, 10, 15, 20 kN
  load_forces: [0 N]

design:
  loop: force
  measured: [F_L, p_A, p_B]       # load cell and pressure transducers
  sample_time: 0.5 ms
  # The PI force loop (robust over design.robustness) meets every linear spec at all 4 points,
  # but the nonlinear 2 kN force step overshoots 8-10 % (spec 5 %) and settles in 0.22-0.28 s
  # (spec 0.2 s): the verdict judges that, so it fails at every point.
  controllers: [pid]
  specs:
    phase_margin: 60 deg
    gain_margin: 6 dB
    bandwidth: 10 Hz
    overshoot: 5 %
    settling_time: 0.2 s

verification:
  scenarios:
    - {type: force_step, size: 2 kN, duration: 0.2 s}   # from each grid force level
