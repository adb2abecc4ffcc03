"""The archive as the sandbox needs it: each skill's index and its prerequisites' indices."""

import json

from codesharp.clients.archive import ArchiveClient
from codesharp.schemas.archive import ArchiveDocument, Graph

PrerequisiteGraph = dict[int, list[int]]


def from_graph(graph: Graph) -> PrerequisiteGraph:
    index = {node.name: node.index for node in graph.nodes}
    table: PrerequisiteGraph = {node.index: [] for node in graph.nodes}
    for edge in sorted(graph.edges, key=lambda e: e.position):
        table[index[edge.target]].append(index[edge.source])
    return table


def from_document(document: ArchiveDocument) -> PrerequisiteGraph:
    index = {skill.name: skill.index for skill in document.skills}
    table: PrerequisiteGraph = {}
    for skill in document.skills:
        elite = next((v for v in skill.versions if v.is_elite), skill.versions[-1])
        table[skill.index] = [index[c.prerequisite] for c in elite.conditions if c.prerequisite in index]
    return table


def load(source: str, timeout_s: float = 30.0) -> PrerequisiteGraph:
    """From an archive service URL, an export file (``codesharp archive export``) or a
    ``/v1/graph`` JSON file."""
    if source.startswith(("http://", "https://")):
        with ArchiveClient(source, timeout=timeout_s) as client:
            return from_graph(client.graph())
    with open(source, encoding="utf-8") as handle:
        data = json.load(handle)
    if isinstance(data, dict) and "nodes" in data:
        return from_graph(Graph.model_validate(data))
    return from_document(ArchiveDocument.model_validate(data))
