"""The networks (torch): the point-voxel network and image encoder (``pvcnn``), the conditional denoiser
(``denoiser``) with its projection conditioning (``projection``), the roof network (``roofnet``), their
configurations (``config``) and checkpoints (``checkpoints``), camera fitting (``camera_fit``) and the device.
The learned correction of the shadow reader's heights is ``engine.heights.correction``."""
