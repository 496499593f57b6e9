"""Opening the project's own ONNX classifiers: one CPU session and the layout the file carries.

The activity and carry classifiers are read the same way: the file must exist, ONNX Runtime
must load it on the CPU with the caller's thread count, and it must hold its layout as JSON
under its metadata key (what ``training`` wrote beside the graph). Every failure names the
file, in the caller's own error type.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def open_classifier(
    path: Path, threads: int, kind: str, metadata_key: str, error: type[Exception]
) -> tuple[Any, dict[str, Any]]:
    """(``onnxruntime.InferenceSession``, the layout under ``metadata_key``) of ``path``, a
    ``kind`` model ("activity", "carry"); raises ``error`` naming the file."""
    import onnxruntime as ort

    if not Path(path).is_file():
        raise error(f"{path}: no such {kind} model")
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    try:
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped errors
        raise error(f"{path}: not a usable ONNX model ({exc})") from exc
    raw = session.get_modelmeta().custom_metadata_map.get(metadata_key)
    if raw is None:
        raise error(f"{path}: no {metadata_key} metadata")
    try:
        layout = json.loads(raw)
    except ValueError as exc:
        raise error(f"{path}: its {metadata_key} metadata is not JSON ({exc})") from exc
    if not isinstance(layout, dict):
        raise error(f"{path}: its {metadata_key} metadata is not a JSON object")
    return session, layout
