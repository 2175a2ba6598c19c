# zenform_msgs/msg/Goal: one robot's own goal and gains, as the world gave them to its slot
# (zenform's Goal message; docs/ros2.md, "A ROS 2 node as a robot's controller").
# Angles in rad, lengths in m, times in s; a limit of 0 means none.

uint64 seq                  # grows each time the world changes this robot's goal
float64 radius_m            # the formation's radius at this robot's bearing
float64 gap_next_rad        # desired counter-clockwise angle from this robot to the next one
float64 gap_prev_rad        # desired counter-clockwise angle from the previous robot to this one
float64 k_r                 # radial gain
float64 k_theta             # spacing gain
float64 k_w                 # disturbance observer gain (0: none)
float64 omega0_rad_s        # the formation's rotation rate
string feedforward          # how the target's velocity is fed forward: known, estimated or none
float64 dob_tau_s           # disturbance observer time constant
float64 max_speed_mps       # the law's speed limit (0: unlimited)
float64 eps_rho_m           # distance below which a bearing is undefined
string model                # the robot's body: point, unicycle or double_integrator
float64 offset_m            # unicycle: its reference point, this far ahead of the axle
float64 model_max_speed_mps # unicycle: |v| limit
float64 max_turn_rate_rad_s # unicycle: |omega| limit
float64 max_accel_mps2      # double integrator: |a| limit
float64 inner_gain_per_s    # double integrator: k_v of its velocity loop a = k_v (u - v)
