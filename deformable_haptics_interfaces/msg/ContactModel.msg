# The local contact model a haptic servo loop renders between simulator replies
# (multirate / intermediate representation: Adachi 1995, Mark et al. 1996).
# One message answers one haptic/pose, like haptic/proxy and haptic/feedback.
# All vectors in header.frame_id (the device frame, haptic_base), SI units.

# stamp: the stamp of the pose this answers; frame_id: the device frame.
std_msgs/Header header

# The simulator's reply count (1, 2, ...): orders replies that share a stamp.
uint64 sequence

# The tool touches the body. When false the other contact fields are zeros and
# the proxy equals tool_position.
bool in_contact

# The device point (tool centre) of the answered pose [m].
geometry_msgs/Point tool_position

# The god-object proxy (tool-sphere centre kept outside the surface) [m].
geometry_msgs/Point proxy

# The contact plane: the surface point under the proxy [m] and the outward unit
# normal (the direction the surface pushes the tool).
geometry_msgs/Point contact_point
geometry_msgs/Vector3 normal

# The tissue's local stiffness at the contact [N/m], 3x3 row-major, symmetric:
# the force on the proxy per metre the proxy is pushed into the surface, from
# the solver's system (the inverse of the compliance at the attached nodes).
float64[9] tissue_stiffness_n_per_m

# The device-proxy coupling stiffness the simulator solved with [N/m].
float64 coupling_stiffness_n_per_m

# Coulomb friction at the proxy (Ruspini et al. 1997 friction cone); 0, 0 is
# frictionless. sticking: the proxy holds its place on the surface (the tangential
# force is inside the static cone); false while it slides or is frictionless.
float64 friction_static
float64 friction_kinetic
bool sticking
