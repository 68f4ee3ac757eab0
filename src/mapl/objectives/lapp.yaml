# LAPP's single overall preference (the paper's baseline), in mapl's own words. LAPP's criteria: velocity
# tracking, no y/z drift, 0.34 m height, no angular velocity, no roll/pitch, periodic gait. LAPP's fourth answer
# ("incomparable", 3) is not used: mapl's answers are 0, 1 and 2 for every prompt.
name: lapp
title: Overall locomotion quality (single preference)
summary: one overall judgment of the robot's locomotion
params:
  target_height: 0.34
fields:
  - feature: lin_vel_xy
    label: The base linear velocity
    text: the robot's x and y velocity in its own frame (columns x, y).
  - feature: lin_vel_z
    label: The vertical velocity
    text: the z component of the base's linear velocity.
  - feature: yaw_rate
    label: The yaw rate
    text: the robot's turning speed about the vertical axis.
  - feature: roll_pitch_rate
    label: The roll and pitch rates
    text: the base's angular rates about its x and y axes (columns roll, pitch).
  - feature: commands
    label: The commands
    text: the desired x velocity, y velocity and yaw rate (columns x, y, yaw).
  - feature: base_height
    label: The base height
    text: the height of the base above the ground beneath it.
  - feature: roll_pitch
    label: The roll and pitch angles
    text: the base's tilt about its x and y axes (columns roll, pitch).
  - feature: foot_contacts
    label: The feet contacts
    text: contact flags of the feet, columns front left, front right, rear left, rear right (1 on the ground).
notes:
  - A negative sign only gives the direction of a velocity.
rules:
  - title: Velocity tracking
    text: The x-y velocity and the yaw rate should follow the commanded values.
  - title: No drift
    text: Velocity that is not commanded should stay near zero; in particular the vertical velocity should be near 0.
  - title: Base height
    text: The base height should stay near {target_height} m.
  - title: No unwanted rotation
    text: The roll and pitch rates should be near 0, and the yaw rate should be only what is commanded.
  - title: Level body
    text: The roll and pitch angles should stay near 0.
  - title: Periodic gait
    text: The feet should step in a regular, periodic pattern, diagonal feet together (trot).
overall:
  - Weigh all six criteria together and judge which trajectory shows the better locomotion overall.
rule_teacher:
  score: >-
    -(mean(1 - exp(-square(norm(lin_vel_xy - commands[:, 0:2])) / 0.25))
      + 0.5 * mean(1 - exp(-square(yaw_rate[:, 0] - commands[:, 2]) / 0.25))
      + mean(square(lin_vel_z[:, 0] / 0.3))
      + mean(square((base_height[:, 0] - target_height) / 0.05))
      + 0.1 * mean(square(norm(roll_pitch_rate)))
      + mean(square(norm(roll_pitch) / 0.2))
      + 0.25 * (1 - mean((foot_contacts[:, 0] == foot_contacts[:, 3])
                         + (foot_contacts[:, 1] == foot_contacts[:, 2])) / 2))
  tolerance: {absolute: 0.01, relative: 0.02}
  error_rate: 0.32   # paper Table (ranking accuracy): LAPP overall 68%
