"""The training objectives: DetNet's map losses, IKNet's rotation and position losses, and learning without forgetting.

``detnet_losses`` builds DetNet's target heatmaps, delta and location maps and their losses (Zhou et al. 2020, §5);
``iknet_losses`` IKNet's rotational, unit-norm and positional terms (§7); ``lwf`` holds the DetNet on MediaPipe's
trunk to the frozen original's outputs. Every term is a pure function of tensors, tied to no device.
May import: ``training.models`` and ``training.convert`` (the networks whose outputs they score), torch and the
add-on's core; never the data, run, export or evaluation stages.
"""
