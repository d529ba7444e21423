"""intent_decision: integrated intention prediction and decision-making for autonomous driving.

The core (``scenarios``, ``features``, ``models``, ``learning``, ``evaluation``) is ROS-free;
``intent_decision.ros`` holds thin ROS 2 node shells over it.
"""

__version__ = "0.1.0"
