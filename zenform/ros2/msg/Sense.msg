# zenform_msgs/msg/Sense: what one robot perceives at one tick of the world, with its goal
# (zenform's Sense message; docs/ros2.md, "A ROS 2 node as a robot's controller").
# Relative vectors are (dx, dy, dvx, dvy), "other minus me", in m and m/s, in frame world.
# A Twist on the robot's cmd_vel answers the latest Sense its robot process published.

std_msgs/Header header      # stamp: the tick's simulated time (0 at the run's first tick); frame_id: world
uint64 tick                 # the world's tick this sensing belongs to
float64[4] target           # the target, relative to this robot
bool has_next
float64[4] next             # the next robot counter-clockwise, relative (when has_next)
bool has_prev
float64[4] prev             # the previous robot, relative (when has_prev)
bool has_target_vel
float64[2] target_vel       # the target's broadcast velocity (when has_target_vel)
bool has_heading
float64 heading             # unicycle: its own heading, rad (when has_heading)
bool has_vel
float64[2] vel              # double integrator: its own velocity, m/s (when has_vel)
zenform_msgs/Goal goal      # this robot's goal, as the world last gave it
