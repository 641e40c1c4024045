"""`rag3dsg serve`: the backend as a service that follows every robot (service.py), its config
(config.py) and its runs folder (runs.py)."""
