"""The served ensemble as one graph: ONNX export, tensor strategies, acting with ONNX Runtime.

``strategies`` (the strategies as tensor programs), ``modules`` (torch modules equal to the
served ensemble's answer, or its fused forward alone), ``export`` (``torch.onnx`` and the graph's
metadata), ``runtime`` (acting with an exported graph in ONNX Runtime, in the server or in a
client), ``cli`` (``seerl export``). docs/export.md describes the graph.
"""
