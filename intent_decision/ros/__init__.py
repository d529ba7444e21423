"""ROS 2 shells over the core: topic contracts, the four nodes, bags and the bring-up.

:mod:`intent_decision.ros.contracts` is the only module that knows message layouts.
"""
