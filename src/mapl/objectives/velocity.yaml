# Velocity tracking (paper Sec. IV-A and appendix "Velocity Preference Prompt"), in mapl's own words.
name: velocity
title: Velocity tracking
summary: how closely the robot follows the commanded x-y linear velocity and yaw rate
params:
  sigma: 0.25   # width of the offline teacher's tracking kernel, (m/s)^2 and (rad/s)^2, as the paper's metric
  close: 0.1    # offline teacher: errors below this at every state count as "very close" (gait tie-break)
fields:
  - feature: lin_vel_xy
    label: The base linear velocity
    text: >-
      the robot's x and y velocity (columns x, y); it tells whether the robot dog is moving forward or
      sideways as asked.
  - feature: yaw_rate
    label: The base angular velocity
    text: the robot's yaw rate, the turning speed about the vertical axis; it tells whether the robot is turning.
  - feature: commands
    label: The commands
    text: >-
      the desired x velocity, y velocity and yaw rate (columns x, y, yaw); compare the robot's motion with
      them to tell whether it follows its commands.
  - feature: foot_contacts
    label: The feet contacts
    text: >-
      whether each foot touches the ground, columns front left, front right, rear left, rear right: 1 means
      on the ground, 0 means in the air. Use it only for the gait pattern rule.
notes:
  - A negative sign only gives the direction of a velocity.
rules:
  - title: Linear velocity tracking (primary criterion)
    text: >-
      At every state, compare the robot's actual x-y linear velocity with the commanded x-y velocity. The
      smaller the deviation, the better the tracking, and preference should fall off smoothly as the deviation
      grows. A very small error may still be preferred slightly over perfect tracking, but that difference must
      stay minimal. Larger errors should lower preference more strongly, yet no single state may on its own
      invalidate a trajectory. A trajectory whose tracking error stays low at every state is preferred over one
      with a higher average error.
  - title: Yaw (angular) velocity tracking (secondary criterion)
    text: >-
      Judge how closely the robot's yaw rate follows the commanded yaw rate across the states, in the same
      smooth and continuous way.
  - title: Gait pattern consistency (conditional criterion)
    text: >-
      A diagonal gait (trot) is encouraged: the front-left and rear-right feet tend to be in the same contact
      state at the same time, and so do the front-right and rear-left feet.
overall:
  - >-
    The decision must take both linear and angular velocity tracking into account, with linear tracking
    weighted 3 times as much as angular tracking.
  - >-
    Consider gait or foot-contact patterns only when both trajectories already track the commanded linear and
    angular velocities very closely at every state.
  - >-
    If one trajectory shows clearly better linear or angular tracking, gait differences must not overturn that
    decision.
rule_teacher:
  # mean over states of a bounded, smooth penalty (Gaussian kernel, as the paper's tracking metric), 3:1 linear:yaw
  score: >-
    -(3 * mean(1 - exp(-square(norm(lin_vel_xy - commands[:, 0:2])) / sigma))
      + mean(1 - exp(-square(yaw_rate[:, 0] - commands[:, 2]) / sigma))) / 4
  # share of states where each diagonal foot pair agrees, used only to break a tracking tie
  tie_break: mean((foot_contacts[:, 0] == foot_contacts[:, 3]) + (foot_contacts[:, 1] == foot_contacts[:, 2])) / 2
  tie_break_when: >-
    max(norm(lin_vel_xy - commands[:, 0:2])) <= close and max(abs(yaw_rate[:, 0] - commands[:, 2])) <= close
  tolerance: {absolute: 0.01, relative: 0.0}
  tie_break_tolerance: 0.05
  error_rate: 0.12        # paper Table (ranking accuracy): MOMQ velocity 88%
  mosq_error_rate: 0.33   # MOSQ velocity 67%
  overall_weight: 1.5     # lambda_velocity in the paper
