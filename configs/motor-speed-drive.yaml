# servo-design run config: a hydraulic-motor speed drive (velocity servo).
#
# A 25 cm^3/rev motor turning a 0.01 kg m^2 load on a 40 l/min servo valve at
# 160 bar. Velocity servos "are more commonly utilized to control the
# rotational speed of a hydraulic motor" (thesis 2.2.2.2): the loop u_v -> shaft
# speed is type 0, so the PI's integral is the "integrating amplifier" that
# removes the speed error. The motor is the chamber equations of a symmetric
# cylinder with the area replaced by D/(2 pi) (docs/model_extended.md): x_p is
# the shaft angle [rad], v_p the speed [rad/s], forces are torques [N m].
#
# Sources of the values: displacement, volumes and leakage are typical of a 25 cm^3 gear or
# axial-piston motor data sheet (cross-port leakage about 0.25 l/min at 25 bar);
# friction torques are assumptions. omega_h = sqrt(2 D^2 E / (V J)) ~ 27 Hz.
#
# Grid: the motor's linearization does not depend on its angle (one position);
# the load torque spans 0 ... 40 N m (p_L up to 100 bar). The schedule runs on
# p_L through a slow filter (ten times the loop's crossover time constant): on
# the raw p_L, the held pressure trims of a speed loop with pressure feedback
# step where p_L crosses a midpoint, and a load step turns that into a limit
# cycle (servo_design.design.schedule.schedule, filter_tau).

name: motor-speed-drive
description: >-
  Hydraulic-motor speed drive: 25 cm^3/rev motor, 0.01 kg m^2 load, 40 l/min
  servo valve at 160 bar; PI speed loop with pressure feedback.

fluid:
  oil: ISO VG 46
  temperature: 40 degC

supply:
  pressure: 160 bar
  tank_pressure: 1 bar

valve:
  rated_flow: 40 l/min
  rated_pressure_drop: 35 bar
  natural_frequency: 80 Hz
  damping: 0.7
  lap: -0.5 %

motor:
  displacement: 25 cm^3          # per revolution
  inertia: 0.01 kg*m^2           # motor and load
  volume_a: 0.05 l
  volume_b: 0.05 l
  internal_leakage: 0.01 l/min/bar
  external_leakage: 0 l/min/bar
  viscous_torque: 0.02 N*m*s
  coulomb_torque: 1 N*m
  static_torque: 0.5 N*m
  load_torque: 0 N*m

lines:
  a: {length: 1 m, diameter: 12 mm}
  b: {length: 1 m, diameter: 12 mm}

operating_grid:
  load_forces: [0, 20, 40]       # load torque [N m]

design:
  loop: velocity
  measured: [v_p, p_A, p_B]      # tachometer and two pressure transducers
  sample_time: 1 ms
  # The PI speed loop (robust over design.robustness) meets the whole verdict at 1 of 3 points:
  # at the other two only its strong integral is robust, and the speed step overshoots 6-11 %
  # (spec 5 %).
  controllers: [pid]
  specs:
    phase_margin: 60 deg
    gain_margin: 6 dB
    bandwidth: 3 Hz
    overshoot: 5 %
    settling_time: 0.3 s

verification:
  scenarios:
    - {type: speed_step, size: 100 rpm}
    - {type: load_step, force: 10}   # +10 N m load torque
