"""Training, data generation and export for handmocap's models, by stage (imports the add-on's core).

Each stage is a subpackage whose ``__init__`` says what it holds and, after "May import:", which other stages it
builds on; imports run one way (``tests/test_training_layout.py`` holds them to those lines):

- ``convert``: MediaPipe's hand models as torch modules → ``models``: DetNet and IKNet → ``losses``;
- ``render``: sampled poses rendered by Cycles → ``data``: the datasets and batches built from them;
- ``runs``: the resumable training loop and its run folder;
- ``export``: the ONNX files (on ``models``, ``convert``, ``runs``); ``evaluation``: the exported models measured
  (on ``data``, ``render``, ``models``, ``convert``).

At the top stay the commands that drive several stages: ``train_detnet`` and ``train_iknet`` (a run of each),
``budgeted_run`` (train, export and evaluate DetNet inside a time budget) and ``build_hand_model`` (the bundled
``assets/hand_model.npz``, from the ``anny`` package: its own dependencies).
"""
