"""Noise schedules (``schedules``) and samplers (``samplers``) (DDPM ancestral and DDIM), plain and centred.

Schedulers are kept apart from the model, as diffusers does: a scheduler only
knows the noise schedule, how to noise a clean cloud, and how to take one
reverse step from a model output. ``centred=True`` is CCD-3DR's CDPM: noise
is centred (its mean over the points subtracted) in the forward process, the
predicted noise is centred, and every x_{t-1} is re-centred, so the cloud's
centre never drifts from the origin.
"""
