"""``handmocap batch``: many captures at once on Dask distributed (a LocalCluster, or a scheduler by address).

- ``jobs``: one ``BatchJob`` per input (its settings, output path and settings hash), the source hash, and the
  per-file JSON report that makes a batch resumable;
- ``worker``: the task run on a Dask worker, with the process's cached onnxruntime sessions (and ``bpy``);
- ``runner``: the client side: the cluster, one future per job with retries, the progress line and the summary.
"""
