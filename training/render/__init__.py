"""Where the training images come from: sampled hand poses, rendered by Blender's Cycles into labelled shards.

``pose_sampler`` draws anatomically plausible poses (named gestures, blends, uniform poses within joint limits) with
a global rotation and a shape β; they pose the renders here and IKNet's batches (``training.data.ik_data``).
``render_params`` draws each image's and shard's camera, placement, skin, lights and forearm, ``render_data``
renders them with Cycles as transparent RGBA shards with their labels, ``pack_renders`` re-encodes a render
folder as WebP, and ``render_sample`` with ``two_hand_sample`` makes the bundled sample clips and their ground truth.
May import: the add-on's core and Blender layer (``bpy`` only where a module renders), numpy; nothing else of
``training``, so every later stage may read what these modules make.
"""
