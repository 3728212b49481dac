"""TensorDict key names used across imap: one place, so that envs, transforms, models and docs agree.

Image keys are channels-first: ``(..., C, H, W)``. Every key a module of imap reads or writes is
defined here (``tests/test_layers.py`` checks that no other module defines one); shapes are per env,
without the batch dimensions.
"""

# --- observations written by KitchenEnv ---------------------------------------------------
RGB = "rgb"  # uint8 (3, H, W)
DEPTH = "depth"  # float32 (1, H, W), metres along the camera z axis; 0 = nothing
INSTANCE = "instance"  # int32 (1, H, W), object id per pixel; 0 = nothing
SEGMENTS = "segments"  # int32 (1, H, W), a segmentation's instances of this frame (1..n, anonymous); 0 = no object
AFFORDANCE = "affordance"  # uint8 (A, H, W), one 0/1 channel per interaction action
ACTION_MASK = "action_mask"  # bool (n_actions,), which actions can succeed now
K = "K"  # float32 (3, 3), OpenCV intrinsics
T_WORLD_CAM = "T_world_cam"  # float32 (4, 4), camera -> world, OpenCV camera axes
T_WORLD_OBJ = "T_world_obj"  # float32 (max_ids, 4, 4), pose of every object id (identity if unused)
HELD_OBJECT = "held_object"  # int64 (), id of the carried object, 0 = none
ACTION_SUCCESS = "action_success"  # bool (1,), the last action did what it says

# --- reward components (weighted once, by imap.transforms.InteractionNavigationReward) ------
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

EPISODE_REWARD = "episode_reward"  # float32 (1,), the reward summed over the episode so far (TorchRL RewardSum)

# --- written by transforms -------------------------------------------------------------
OBSERVATION = "observation"  # float32 (5, H, W): RGB in [0, 1] then affordance masks
OBJECT_COVERAGE = "object_coverage"  # float32 (1,), OC
POSITION_COVERAGE = "position_coverage"  # float32 (1,), PC

# written by imap.transforms.PanopticMapping (ids are the env's instance ids)
OBSERVED_VOXELS = "observed_voxels"  # int64 (max_ids,), observed surface voxels of each id's submap
COMPLETENESS = "completeness"  # float32 (max_ids,), fraction of each id's ground-truth mesh observed; NaN: never evaluated
MAP_OBSERVED_VOXELS = "map_observed_voxels"  # int64 (1,), observed voxels of all object and part submaps
VOXEL_GAIN = "voxel_gain"  # float32 (1,), object and part voxels newly observed this step
OBJECT_VOXEL_GAIN = "object_voxel_gain"  # float32 (1,), voxels of movable objects newly observed this step

# written by imap.transforms.QualityMap, read by the ScanBot macro env
QUALITY_MAP = "quality_map"  # float32 (C, S, S) in [0, 1], the egocentric crop of the top-down quality map

# --- written by the policy modules (imap.models.policy) -----------------------------------
HIDDEN = "hidden"  # float32 (hidden,), trunk features shared by the actor and critic heads; never stored
LOGITS = "logits"  # float32 (n_actions,), unmasked action logits
STATE_VALUE = "state_value"  # float32 (1,), the critic's value
EMBEDDING = "embedding"  # float32 (hidden,), CNN features the GRU reads (model.memory: gru); never stored
# the GRU's state (model.memory: gru): float32 (1, memory_size); zeros at episode start (TorchRL's
# TensorDictPrimer, imap.transforms.memory_primer); the policy writes ("next", RECURRENT_STATE)
RECURRENT_STATE = "recurrent_state"
IS_INIT = "is_init"  # bool (1,), first step of an episode (TorchRL's InitTracker, first in every chain)

# --- written by the PPO update (imap.rl.trainer; the names ClipPPOLoss reads by default) ---
ADVANTAGE = "advantage"  # float32 (1,)
VALUE_TARGET = "value_target"  # float32 (1,)
