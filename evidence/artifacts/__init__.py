"""Stage artifacts that other stages read: one owner module each, with a writer and a
validating reader.

A consumer never opens another stage's files by hand; it calls the owner's reader,
which checks keys, shapes, dtypes and finiteness and raises
:class:`evidence.errors.ArtifactError` (exit 2) naming the file and what is wrong.

=====================  ==============================  ==========================
module                 file (in the stage directory)   written by stage
=====================  ==============================  ==========================
``dataset_info``       ``dataset.json``                ``data``
``pool``               ``pool.npz``                    ``embeddings``
``dictionary``         ``dictionary.npy``              ``ksvd``
``codes``              ``codes.npz``, ``atom_stats.npz`` ``codes``
=====================  ==============================  ==========================

The trained model (``model.pt`` of the ``training`` stage) is written by
:mod:`evidence.training.loop` and read with :func:`evidence.model.load_trained`.

Where a run folder keeps each stage's folder and emitted items is :mod:`.layout` (an
owner's ``STAGE`` and ``FILENAME`` locate its file); figures of stages and aggregate
bundles are written by :mod:`.figures` alone.
"""
