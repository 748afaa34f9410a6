# Pressures of the arm's pneumatic cylinders, one value per cylinder.
# Published by the arm's valve controller (commanded) and by the simulator (commanded and current).

std_msgs/Header header

# Gauge pressure of each cylinder in pascals (Pa). Cylinder c of layer l is at index 8*l + c.
# Variable length: the estimator checks it against its configured cylinder count (40 on this arm)
# and rejects a message of any other length.
float64[] pressures
