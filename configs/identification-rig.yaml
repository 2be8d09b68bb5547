# servo-design run config: a test rig whose bulk modulus, friction and valve flow are to be identified
name: identification-rig
description: >-
  Test rig: 50/28 x 300 mm differential cylinder, 20 l/min servo valve, 160 bar,
  200 kg slide. Catalogue values; the bulk modulus, the viscous friction and the
  valve's real flow are identified from data/identification/ (docs/identification.md).

fluid:
  bulk_modulus: 1.4 GPa     # catalogue value of the oil: the rig's hoses and air make it lower
supply: {pressure: 160 bar, tank_pressure: 0 bar}
valve:
  rated_flow: 20 l/min
  rated_pressure_drop: 35 bar
  natural_frequency: 100 Hz
  damping: 0.7
  lap: 0 %
cylinder: {bore: 50 mm, rod: 28 mm, stroke: 300 mm, dead_volume_a: 0.1 l, dead_volume_b: 0.1 l}
lines:                      # short hoses, lumped into the dead volumes
  a: {length: 0 m}
  b: {length: 0 m}
load: {mass: 200 kg}
friction: {viscous: 2500 N*s/m, coulomb: 0 N, static: 0 N}
options: {include_oil_mass: false}
operating_grid:
  positions: {start: 60 mm, stop: 240 mm, num: 3}
design:
  loop: position
  measured: [x_p]
  sample_time: 0.5 ms
  controllers: [p]
  specs: {phase_margin: 60 deg, gain_margin: 6 dB}
identification:
  parameters:               # fitted when --fit is not given
    fluid.bulk_modulus.value: {min: 0.2 GPa, max: 3 GPa}
    friction.viscous: {min: 100 N*s/m, max: 50000 N*s/m}
    valve.rated_flow: {}
  noise: {x_p: 5 um, p_A: 0.3 bar, p_B: 0.3 bar}
  intervals: profile
report:
  formats: [html, pdf]
