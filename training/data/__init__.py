"""What a training or evaluation batch is: DetNet's crops with their labels, and IKNet's joint inputs.

``render_dataset`` crops the rendered shards (``training.render``) and composites them over the licence-checked
photos of ``backgrounds``, with the augmentation of ``augment``; ``hand_datasets`` reads FreiHAND and RHD, for users who
have them, as the same evaluation crops; ``detnet_data`` defines DetNet's batch and a toy set of painted hands for smoke
tests; ``ik_data`` turns sampled poses into IKNet inputs with a noise model of DetNet's errors. (DetNet's own
predictions as IKNet data, "posdata", are made by running an exported DetNet: ``training.evaluation.posdata``.)
May import: ``training.render`` (the pose sampler, the shard layout), the add-on's core and inference layers, numpy,
OpenCV and torch; never the loss, run, export or evaluation stages.
"""
