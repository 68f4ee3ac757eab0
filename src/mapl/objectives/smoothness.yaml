# Smoothness (paper Sec. IV-A and appendix "Smoothness Preference Prompt"), in mapl's own words.
name: smoothness
title: Smoothness
summary: how smooth the joint action commands are, and whether the feet stumble
params:
  stumble_weight: 0.5   # offline teacher: cost of one stumbling step, in units of mean per-step action change
fields:
  - feature: action_change
    label: The sum of joint action change (delta u)
    text: >-
      the accumulated change of the joint action commands over each interval between states ({steps} control
      steps in all, about {interval_seconds} s per state). It is already computed for you as the sum, over the
      interval's control steps and over the 12 joints, of the absolute difference between consecutive action
      commands.
  - feature: stumble
    label: The stumbles
    text: >-
      the number of stumble events in each interval: a foot slipping, scraping or skidding, not properly
      supporting the robot's weight while it meets strong sideways forces.
rules:
  - title: Action smoothness
    text: We prefer the trajectory with the smaller overall joint action change.
  - title: Stumble avoidance
    text: >-
      Trajectories with fewer or weaker stumble events are strictly preferred over those with more frequent or
      more severe stumbles. If one trajectory clearly stumbles while the other does not, prefer the one that
      does not stumble, even if its action smoothness is slightly worse.
overall:
  - Action smoothness and stumble behaviour jointly determine the trajectory's quality.
  - Severe stumbling should dominate the decision.
  - When the stumble difference is minor, action smoothness should be the main deciding factor.
  - Preference should degrade smoothly and continuously, not through hard thresholds.
rule_teacher:
  # mean per-step action change plus a linear price per stumbling step: one clear stumble outweighs slightly
  # rougher actions, many stumbles dominate, equal stumbles leave the decision to smoothness
  score: -(sum(action_change) / steps + stumble_weight * sum(stumble))
  tolerance: {absolute: 0.01, relative: 0.02}
  error_rate: 0.02        # paper Table (ranking accuracy): MOMQ smoothness 98%
  mosq_error_rate: 0.02   # MOSQ smoothness 98%
  overall_weight: 0.1     # lambda_smoothness in the paper (flat terrains)
