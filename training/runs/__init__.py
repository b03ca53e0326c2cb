"""A training run: the resumable loop shared by DetNet and IKNet, and the bookkeeping of its folder.

``loop`` trains a task (its model, batches and losses) into a run folder outside the repository, checkpointing and
resuming so that a resumed run sees the batches an uninterrupted one would; ``loop_cli`` is the command-line half
every training script shares; ``run_dirs`` keeps run folders out of the checkout, ``run_log`` writes the loss CSV
and its plot, and ``lineage`` flattens a run's chain of ``init_from`` ancestors for the provenance of an export.
May import: torch, numpy, matplotlib and the add-on's core; nothing else of ``training`` (a task brings its own
model, data and losses), so the export stage and the training scripts at the top of ``training`` build on it.
"""
