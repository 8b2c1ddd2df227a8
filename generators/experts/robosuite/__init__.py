"""Waypoint experts for the robosuite family, driving robosuite's OSC_POSE delta controller.

robosuite ships no scripted experts; these are the project's, one module per task family:
`pick_place` (Lift, Stack, PickPlaceCan), `nut_assembly` (NutAssemblySquare), `door` (Door), on the
shared machinery of `waypoints` (phases, the OSC action) and `arm` (what differs between arms, measured
from the simulator at reset instead of tabulated: where the finger pads sit relative to the
end-effector site, which eef axis the fingers close along, and how fast the gripper closes; Jaco's
fingers are ~20x slower than the parallel grippers).
"""
from generators.experts.robosuite.door import DoorExpert
from generators.experts.robosuite.nut_assembly import NutAssemblySquareExpert
from generators.experts.robosuite.pick_place import LiftExpert, PickPlaceCanExpert, StackExpert
from generators.experts.robosuite.waypoints import Phase, RobosuiteWaypointExpert

__all__ = ["DoorExpert", "LiftExpert", "NutAssemblySquareExpert", "Phase", "PickPlaceCanExpert",
           "RobosuiteWaypointExpert", "StackExpert"]
