"""Batches of work (matching many queries, an evaluation, an import) run in this process's pool
or on a Dask distributed cluster.

``records``: what one query of a batch match gives, the same wherever it runs; ``partial``: the
file of finished queries a batch resumes from; ``cluster``: the scheduler, its checks and the
driver that submits chunks and gathers them as they finish; ``worker``: the tasks a Dask worker
runs and the state it keeps warm between them. Nothing here imports Dask until a scheduler is
named.
"""
