"""The scene graph: typed nodes and edges, and graph.json."""
