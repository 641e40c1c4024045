"""How providers are chosen and built.

Each role (segmenter, embedder, VLM, caption merger, relation judge) has one config class per
provider. A config names its provider (`kind`, a class attribute) and builds it
(`build(context)`); the role's field is the union of those classes, which the command line
offers as subcommands (`perception.segmenter:sam`, `providers.vlm:endpoint`, ...) and a saved
config records by `kind`. So the command line shows the options of the chosen provider only,
and adding a provider is one class and one entry in its role's union.

`BuildContext` is what a provider may need besides its own settings: the model registry, the
synthetic world's side channel (simulated providers only), the build's edge threshold (the
geometric judge's reach of "near") and the shared endpoint clients.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Annotated, Any, Optional, Union

import tyro

from backend.models import ModelsConfig
from shared.config import provider_kind
from shared.errors import ConfigError

if TYPE_CHECKING:
    from backend.edges.candidates import EdgeCandidateConfig
    from backend.llm.client import ChatClient, ChatClientConfig
    from backend.simulated.truth import SimulationTruth


def provider_union(*configs: type) -> Any:
    """The type of a role's field: one tyro subcommand per provider config, named by its `kind`."""
    for config in configs:
        if provider_kind(config) is None:
            raise TypeError(f"{config.__name__} needs a class attribute `kind` naming its provider")
    return Union[tuple(Annotated[config, tyro.conf.subcommand(config.kind)] for config in configs)]


@dataclass
class BuildContext:
    """What a provider config may need to build its provider, beside its own settings."""

    models: ModelsConfig = field(default_factory=ModelsConfig)
    """Where each model file comes from (backend/models.py)."""
    simulation: Optional[SimulationTruth] = None
    """The synthetic world's side channel (backend/simulated/truth.py); None on real captures."""
    edges: Optional[EdgeCandidateConfig] = None
    """The build's edge candidate threshold (the geometric judge's reach of "near"); defaults when None."""
    delta_sample: Optional[float] = None
    """The mapping's downsampling step, which scales that threshold; its default when None."""
    vlm_endpoint: Optional[ChatClientConfig] = None
    """The VLM's endpoint when the VLM is one: LLM roles that share it send their calls there."""
    _clients: dict[str, Any] = field(default_factory=dict)

    def require_simulation(self, what: str) -> SimulationTruth:
        """The side channel, or a clear error naming the provider that needs it."""
        if self.simulation is None:
            raise ConfigError(f"the simulated {what} runs only on captures of the synthetic world (no world.json beside "
                             "the capture); choose a real or embedded provider on real data")
        return self.simulation

    def chat_client(self, config: ChatClientConfig) -> ChatClient:
        """One client per distinct endpoint config, shared by every role that uses it (one
        concurrency limit, one cache, one usage count)."""
        from backend.llm.client import ChatClient

        key = json.dumps(asdict(config), sort_keys=True, default=str)
        if key not in self._clients:
            self._clients[key] = ChatClient(config)
        return self._clients[key]

    def clients(self) -> list:
        """The endpoint clients built so far, in the order they were first asked for."""
        return list(self._clients.values())
