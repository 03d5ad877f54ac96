"""The topic contract between the simulator node and the bridge node, in one place.

Both nodes import their topic names, frame and the coupling default from here, so
the two sides cannot drift apart; docs/ARCHITECTURE.md walks the same contract in
prose. Names are relative, so a namespace or a remap moves both ends together.

- ``haptic/pose`` (PoseStamped, bridge -> sim): the stylus pose in the device frame.
- ``haptic/wrench`` (WrenchStamped, bridge -> sim): the user's force (force-input mode).
- ``haptic/buttons`` (Joy, bridge -> sim): the stylus buttons.
- ``haptic/proxy`` (PoseStamped, sim -> bridge): the god-object position answering
  one pose; its stamp is that pose's stamp.
- ``haptic/feedback`` (WrenchStamped, sim -> bridge): k (proxy - tool), the force the
  bridge's coupling renders for that proxy in steady state, with the stiffness the
  bridge announced; stamped like the proxy. A diagnostic and, scaled by the
  bridge's ``coupling.feedforward_gain``, a feed-forward term.
- ``haptic/contact`` (deformable_haptics_interfaces/ContactModel, sim -> bridge): the
  local contact model of the same reply (contact plane, proxy, the tissue's 3x3
  stiffness, friction), stamped like the proxy; the bridge's servo loop renders it
  every tick between replies (haptic_bridge.local_model).
- ``haptic/coupling`` (Float64, bridge -> sim, latched): the coupling stiffness k
  [N/m] the bridge renders (after its passivity clamp). The bridge owns the one
  coupling; the simulator's proxy solve uses the announced k.

Several tools (the simulator's ``tools.names``): each tool has the whole ``haptic/*``
set under its name, ``<name>/haptic/pose`` ... ``<name>/haptic/contact``
(:func:`tool_topic`); a bridge started in namespace ``/<name>`` uses exactly those. The
unnamed tool ('') is the node's own ``haptic/*``.
"""
import re
TOPIC_POSE = 'haptic/pose'
TOPIC_WRENCH = 'haptic/wrench'
TOPIC_BUTTONS = 'haptic/buttons'
TOPIC_PROXY = 'haptic/proxy'
TOPIC_FEEDBACK = 'haptic/feedback'
TOPIC_COUPLING = 'haptic/coupling'
TOPIC_CONTACT = 'haptic/contact'
TOPIC_REFINE = '~/refine'
TOPIC_TOOL_MARKERS = 'mesh/tool_markers'
"""visualization_msgs/MarkerArray (sim ->, frame ``world``): tool, proxy and feedback arrow
for RViz (tf_frames.py); /tf_static carries world -> haptic_base."""

DEVICE_FRAME = 'haptic_base'
"""Default frame of every haptic/* topic (ROS z-up, metres)."""

SCENE_FRAME = 'world'
"""Default frame of the mesh topics."""

DEFAULT_COUPLING_STIFFNESS_N_PER_M = 200.0
"""The bridge's default coupling stiffness, and what the simulator assumes until the
bridge has announced its own on ``haptic/coupling``."""


TOOL_NAME = re.compile(r'[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*\Z')
"""A tool name: ROS name tokens (a letter or _, then letters, digits, _) joined by '/'."""


def tool_topic(tool_name: str, topic: str) -> str:
    """The name of ``topic`` (a relative ``haptic/*`` name) for the tool ``tool_name``.

    ``tool_topic('left', TOPIC_POSE)`` is ``'left/haptic/pose'``; the unnamed tool ('')
    keeps ``topic`` as it is.
    """
    return f'{tool_name}/{topic}' if tool_name else topic
