# Stability (paper Sec. IV-A and appendix "Stability Preference Prompt"), in mapl's own words.
name: stability
title: Stability
summary: how well the robot keeps its base at the target height, without bouncing or rocking
params:
  target_height: 0.34   # m, the paper's target base height
  height_scale: 0.03    # offline teacher: height deviation (m) that costs as much as the other terms' units
  vz_scale: 0.1         # offline teacher: vertical velocity (m/s) of unit cost
  rate_scale: 0.5       # offline teacher: roll/pitch rate (rad/s) of unit cost
fields:
  - feature: base_height
    label: The base height
    text: >-
      the height of the robot's base (torso) above the ground beneath it, one value per state. It should stay
      close to {target_height} m with minimal fluctuation.
  - feature: lin_vel_z
    label: The vertical linear velocity
    text: the z component of the base's linear velocity. Values should be near 0, so that the base does not bounce.
  - feature: roll_pitch_rate
    label: The roll/pitch angular velocity
    text: >-
      the base's angular rates about its x axis (roll) and y axis (pitch), columns roll, pitch. Their
      magnitudes should be close to 0, so that the base does not rock.
rules:
  - title: Base height consistency
    text: >-
      The base height should stay very close to {target_height} m throughout the trajectory. Even small
      deviations should noticeably lower preference, and larger deviations should quickly make the trajectory
      much worse, regardless of the other factors.
  - title: Vertical motion suppression
    text: >-
      The base should show minimal vertical motion. Occasional tiny vertical velocities are acceptable, but
      larger vertical oscillations, in either direction, should be penalised more and more strongly.
  - title: Roll / pitch motion smoothness
    text: >-
      Roll and pitch angular velocities should stay small and smooth. Persistent rocking or oscillation should
      gradually lower preference, even when no single state is extreme.
overall:
  - All three factors contribute jointly to the stability quality.
  - A large violation in any single factor should dominate the decision.
  - Preference should degrade smoothly and continuously, not through hard thresholds.
rule_teacher:
  # height: exponential (noticeable at once, explodes for large deviations); vz: quadratic (tiny is fine);
  # roll/pitch rates: mean of squares (persistent rocking adds up)
  score: >-
    -(mean(exp(abs(base_height[:, 0] - target_height) / height_scale) - 1)
      + mean(square(lin_vel_z[:, 0] / vz_scale))
      + mean(square(norm(roll_pitch_rate) / rate_scale)))
  tolerance: {absolute: 0.01, relative: 0.02}
  error_rate: 0.24        # paper Table (ranking accuracy): MOMQ stability 76%
  mosq_error_rate: 0.33   # MOSQ stability 67%
  overall_weight: 1.0     # lambda_stability in the paper
