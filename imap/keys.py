"""TensorDict key names used across imap: one place, so that envs, transforms, models and docs agree.

Image keys are channels-first: ``(..., C, H, W)``.
"""

# --- observations written by KitchenEnv ---------------------------------------------------
RGB = "rgb"  # uint8 (3, H, W)
DEPTH = "depth"  # float32 (1, H, W), metres along the camera z axis; 0 = nothing
INSTANCE = "instance"  # int32 (1, H, W), object id per pixel; 0 = nothing
AFFORDANCE = "affordance"  # uint8 (A, H, W), one 0/1 channel per interaction action
ACTION_MASK = "action_mask"  # bool (n_actions,), which actions can succeed now
K = "K"  # float32 (3, 3), OpenCV intrinsics
T_WORLD_CAM = "T_world_cam"  # float32 (4, 4), camera -> world, OpenCV camera axes
T_WORLD_OBJ = "T_world_obj"  # float32 (max_ids, 4, 4), pose of every object id (identity if unused)
HELD_OBJECT = "held_object"  # int64 (), id of the carried object, 0 = none
ACTION_SUCCESS = "action_success"  # bool (1,), the last action did what it says

# --- reward components (weighted by transforms) --------------------------------------------
NEW_INTERACTION = "new_interaction"  # float32 (1,), number of objects interacted with for the first time
NEW_CELL = "new_cell"  # float32 (1,), 1 when the agent entered a grid cell for the first time

# --- metric inputs ----------------------------------------------------------------------
INTERACTED_OBJECTS = "interacted_objects"  # int64 (1,)
VISITED_CELLS = "visited_cells"  # int64 (1,)
REACHABLE_CELLS = "reachable_cells"  # int64 (1,)
INTERACTABLE_OBJECTS = "interactable_objects"  # int64 (1,)

# --- standard TorchRL keys -------------------------------------------------------------
ACTION = "action"
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"

# --- written by transforms -------------------------------------------------------------
OBSERVATION = "observation"  # float32 (5, H, W): RGB in [0, 1] then affordance masks
OBJECT_COVERAGE = "object_coverage"  # float32 (1,), OC
POSITION_COVERAGE = "position_coverage"  # float32 (1,), PC
