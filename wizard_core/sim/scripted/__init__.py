"""A scripted LIBERO expert on privileged simulator state, driven by each task's BDDL goal.

It reads object poses and bounding boxes, site regions and articulation joints from MuJoCo and
emits OSC_POSE delta actions (7-D, the policy's action space). Primitives: top-down pick
(bowls by the rim on the side with most clearance), place on an object / into a region,
push a plate (from inside its rim), move an object out of a drawer's way, open / close a
drawer, turn a stove knob; compound goals run their
primitives in sequence. The expert is closed-loop on state; the demo it yields is the action
sequence, which replays deterministically from the same initial state.

`action_noise` > 0 records DART-style demonstrations (Laskey et al., 2017): each executed action
is the expert's plus seeded Gaussian noise on its six arm dimensions, while the label kept for
training is the expert's own action at the perturbed state. The demos then visit states beside
the nominal path and show the correction back, which a policy trained on them needs when its
own small errors compound in closed loop.

These demonstrations are scripted, not human: datasets made from them are labelled so.

The expert is one class built in layers, each a module:

  scene.py       privileged reads of the MuJoCo state: bodies, boxes, sites, joints, rays
  motion.py      the hand: OSC_POSE delta actions toward a pose, holds, the gripper, DART noise
  grasp.py       top-down grasps and placing (on, into, into a narrow slot)
  primitives.py  drawers, the stove knob, pushing a plate, clearing a drawer's way
  planner.py     a BDDL goal to a sequence of primitives, and the episode (`ScriptedExpert.run`)
"""

from wizard_core.sim.scripted.grasp import Dropped
from wizard_core.sim.scripted.motion import CLOSE, OPEN, POS_SCALE, ROT_SCALE, Trace
from wizard_core.sim.scripted.planner import ScriptedExpert
from wizard_core.sim.scripted.scene import Box, ExpertFailure, Scene

__all__ = ["CLOSE", "OPEN", "POS_SCALE", "ROT_SCALE", "Box", "Dropped", "ExpertFailure", "Scene", "ScriptedExpert",
           "Trace"]
