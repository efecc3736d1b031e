# Section 7 of Morarescu & Brogliato, with the errata of shared/paper/NOTES.md.
# ROS 2 parameter-file format: `ros2 run flexjoint <node> --ros-args --params-file config/paper.yaml`
/**:
  ros__parameters:
    arm:
      joints: [joint1, joint2]
      model: two_link
      link_lengths: [0.5, 0.5]        # l1, l2 [m]
      link_masses: [1.0, 1.0]         # m1, m2 [kg]
      link_inertias: [0.5, 0.5]       # I1, I2 about the centres of mass [kg m^2]
      link_com: [0.25, 0.25]          # centre of mass at mid-link [m]
      motor_inertias: [0.1, 0.1]      # J1, J2 [kg m^2]
      stiffness: [2000.0, 2000.0]     # K = diag(2000, 2000) [N m/rad]
      gravity: 9.8                    # [m/s^2] along -y
      torque_limit: [200.0, 200.0]    # |U_i| [N m]
      initial:
        q: [1.5, -0.9]                # [rad], q2 relative to link 1
        theta: [1.5, -0.9]
    constraints:
      names: [floor, wall]
      floor: {normal: [0.0, 1.0], offset: 0.0, restitution: 0.0}    # y >= 0
      wall: {normal: [-1.0, 0.0], offset: 0.7, restitution: 0.0}    # 0.7 - x >= 0
    integrator:
      h: 0.001
      theta_mj: 0.5
      activation_tolerance: 1.0e-9
      contact_tolerance: 1.0e-6       # persistent contact: stays in the LCP while gap <= this [m]
      projection: true                # Moreau-Jean with direct projection: no lasting penetration
    simulator:
      mode: realtime
      max_missed_commands: 20
      lockstep_timeout: 1.0
      diagnostics_period: 1.0
    control:
      law: flexible                   # flexible: eqs. (4)-(5); rigid: Slotine-Li baseline (7.1)
      gamma_1: 10.0
      gamma_2: 1.0
      K_f: 0.5                        # reference implementation's value
      nu_p: [10.0, 10.0]              # desired contact forces (12) [N]: floor, wall
      V_rise_limit: 50.0              # controller node: V (6) risen this much above V(t0) -> action
      V_rise_action: stop             # stop commanding (the arm faults, brakes) | report
    task:
      circle:                         # NOTES 1: radius 0.5 m, centre (0.7, 0), 10 s, CCW from (0.7, 0.5)
        center: [0.7, 0.0]
        radius: 0.5
        period: 10.0
        phase0: 1.5707963267948966    # pi/2
        ccw: true
      nu: 10.0                        # (7)-(8), exponent 1/2 (NOTES 2)
      nu_1: 0.1                       # (10)
      approach_duration: 0.5          # tau_1 - tau_0 [s]
      max_approach_depth: 0.05        # [m]
      slide_duration: 0.3             # [s]
      ramp_duration: 0.3              # (18): C_1 = nu_h / ramp_duration
      takeoff_duration: 0.3           # epsilon of (19) [s]
      takeoff_acceleration: 0.5       # a of (19) [m/s^2]
      transition_timeout: 2.0         # bound on I_k = [tau_0, t_f] (Prop. 1 (a)) [s]
      transition_fallback: constrained  # at the bound: plastic closure (constrained) | abort
      detection:
        impact_gap: 1.0e-6
        impact_velocity: 1.0e-3       # t0 by the gap: gap rate >= -this (percussion applied)
        impact_force: 1.0e-6
        settle_gap: 1.0e-6
        settle_velocity: 1.0e-4
        settle_dwell: 0.02            # after the sample that closed the contact [s]
        settle_force_ratio: 0.7       # over the dwell: min lambda_i >= this * max lambda_i
        release_force: 0.05
