"""MaterialX documents USD cannot compose (usd-core has no .mtlx file format), read with the
MaterialX Python library (the `materialx` package) and seen through the same small node
interface as USD shade networks (see materials.py): `id` is the node-definition name the
MaterialX standard libraries use (ND_<category>_<type>), inputs are values or connections
(nodename, nodegraph + output, interfacename).
"""

from __future__ import annotations

import os
from functools import lru_cache

import numpy as np

from usdlightvol.errors import BakeError


def _mx():
    try:
        import MaterialX
    except ImportError as e:  # a dependency, but say what is missing rather than trace back
        raise BakeError(f"the MaterialX Python library is needed to read .mtlx documents: {e}") from None
    return MaterialX


def read_document(path: str):
    """The MaterialX document at path (cached while the file is unchanged); BakeError naming
    it when it cannot be read."""
    try:
        stamp = os.stat(path).st_mtime_ns
    except OSError as e:
        raise BakeError(f"{path}: cannot read MaterialX document: {e.strerror}") from None
    return _read_document(path, stamp)


@lru_cache(maxsize=64)
def _read_document(path: str, stamp: int):
    mx = _mx()
    doc = mx.createDocument()
    try:
        mx.readFromXmlFile(doc, path)
    except Exception as e:  # MaterialX raises its own exception types
        raise BakeError(f"{path}: cannot read MaterialX document: {e}") from None
    return doc


def find_surface(doc, path: str, material_name: str) -> MtlxNode | None:
    """The surface shader node of the surfacematerial called material_name (None if absent)."""
    mat = doc.getNode(material_name)
    if mat is None or mat.getCategory() != "surfacematerial":
        return None
    inp = mat.getInput("surfaceshader")
    node = inp.getConnectedNode() if inp is not None else None
    return MtlxNode(node, path) if node is not None else None


def material_names(doc) -> list[str]:
    return [n.getName() for n in doc.getNodes() if n.getCategory() == "surfacematerial"]


class MtlxPort:
    def __init__(self, inp, node: MtlxNode):
        self.inp, self.node = inp, node

    def resolve(self):
        """('node', MtlxNode, output name) for a connection, ('value', array or str) for a value, or None."""
        inp, doc_path = self.inp, self.node.doc_path
        if inp.getNodeName():
            up = inp.getConnectedNode()
            return ("node", MtlxNode(up, doc_path), inp.getOutputString() or "out") if up is not None else None
        if inp.getNodeGraphString():
            graph = inp.getDocument().getNodeGraph(inp.getNodeGraphString())
            if graph is None:
                return None
            out = graph.getOutput(inp.getOutputString()) if inp.getOutputString() else (graph.getOutputs() or [None])[0]
            up = out.getConnectedNode() if out is not None else None
            return ("node", MtlxNode(up, doc_path), out.getOutputString() or "out") if up is not None else None
        if inp.getInterfaceName():
            graph = inp.getParent().getParent()
            outer = graph.getInput(inp.getInterfaceName()) if graph is not None else None
            return MtlxPort(outer, self.node).resolve() if outer is not None else None
        if not inp.getValueString():
            return None
        if inp.getType() == "filename":
            value = inp.getResolvedValueString()
            if value and not os.path.isabs(value):
                value = os.path.join(os.path.dirname(doc_path), value)
            return ("value", value)
        v = inp.getValue()
        try:
            arr = np.array(v.asTuple() if hasattr(v, "asTuple") else v, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            return None
        return ("value", arr)

    def colour_space(self) -> str:
        return str(self.inp.getActiveColorSpace() or "")


class MtlxNode:
    def __init__(self, node, doc_path: str):
        self.mx_node, self.doc_path = node, doc_path
        self.id = f"ND_{node.getCategory()}_{node.getType()}"
        self.path = f"{doc_path}:{node.getNamePath()}"

    def input(self, name: str) -> MtlxPort | None:
        inp = self.mx_node.getInput(name)
        return MtlxPort(inp, self) if inp is not None else None
