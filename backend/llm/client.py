"""The one OpenAI-compatible chat client behind every VLM and LLM call.

It reaches GPT-4o (api.openai.com), vLLM serving LLaVA-1.5-7b, Ollama, or anything else that
speaks POST {base_url}/chat/completions, through the official `openai` package:

- images go as base64 PNG data URLs in OpenAI's content-parts format, attached to the question;
- retries on 408/409/429/5xx and connection errors, and Retry-After, are the openai package's
  own; only its exponential backoff delays are replaced by `initial_backoff_s` / `max_backoff_s`
  (the package has no public setting for them; see `_openai_client`);
- `max_concurrency` bounds simultaneous requests, from `chat_many` and from callers' threads;
- answers are cached by content hash (backend.llm.cache), so a re-run sends no request and
  spends no token;
- answers are capped in size before anything parses them: the HTTP body is asked for
  uncompressed and read up to `max_response_bytes` (the read stops there), the answer text may
  hold at most `max_answer_chars`; an answer over either limit raises `OversizedAnswer` and is
  never cached or returned;
- tokens and cost are counted per role (`usage`).

The API key is read from the environment variable named in the config when the client is
built. It is handed to the openai client and nowhere else: not to configs, cache files, usage,
logs or error messages (errors are scrubbed of it in case a server echoes it).
"""

from __future__ import annotations

import base64
import json
import logging
import os
import re
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import cv2
import numpy as np

from backend.llm.cache import CachedAnswer, ResponseCache, request_key
from backend.llm.prompt_files import RenderedPrompt
from backend.types import ProviderUsage
from shared.errors import ConfigError

log = logging.getLogger(__name__)

OPENAI_BASE_URL = "https://api.openai.com/v1"
NO_KEY_PLACEHOLDER = "no-key"
"""Sent as the bearer token when `api_key_env` is None (local servers that check no key)."""


@dataclass
class ChatClientConfig:
    """An OpenAI-compatible chat endpoint and how to call it."""

    base_url: str = OPENAI_BASE_URL
    """API root ending in /v1: OpenAI, vLLM (http://host:8000/v1) or Ollama (http://host:11434/v1)."""
    model: str = "gpt-4o"
    """Model name as the server knows it ("gpt-4o", "llava-hf/llava-1.5-7b-hf", "llava:7b", ...)."""
    api_key_env: Optional[str] = "OPENAI_API_KEY"
    """Name of the environment variable holding the API key (never the key itself); None: the server needs none."""
    timeout_s: float = 60.0
    """Seconds one HTTP attempt may take before it counts as failed (and is retried)."""
    max_retries: int = 4
    """Retries after the first attempt on 408/409/429/5xx, timeouts and connection errors (openai's policy)."""
    initial_backoff_s: float = 0.5
    """Delay before the first retry when the server sends no Retry-After, seconds; doubles each retry."""
    max_backoff_s: float = 8.0
    """Cap on the doubling delay between retries, seconds (a server's Retry-After up to 120 s is honoured as sent)."""
    max_concurrency: int = 4
    """Requests in flight at once, across chat_many and all threads sharing this client."""
    temperature: float = 0.0
    """Sampling temperature; 0 makes answers as repeatable as the server allows (and cacheable)."""
    max_tokens: int = 256
    """Completion token limit per request."""
    cache_dir: Optional[str] = ".rag3dsg-cache/llm"
    """Folder of the response cache (relative paths from the working directory), so a re-run costs nothing; None disables caching."""
    price_per_1k_prompt_tokens_usd: float = 0.0025
    """US dollars per 1000 prompt tokens, for the run's cost (GPT-4o's list price at writing; 0 for local servers)."""
    price_per_1k_completion_tokens_usd: float = 0.01
    """US dollars per 1000 completion tokens (GPT-4o's list price at writing; 0 for local servers)."""
    image_detail: Optional[str] = None
    """OpenAI's image "detail" ("low", "high", "auto"); None leaves it out (servers that do not know it)."""
    system_role: bool = True
    """Send the system text as a system turn; False prepends it to the first user turn (chat templates without one)."""
    max_response_bytes: int = 1_048_576
    """Largest HTTP response body read, bytes (1 MiB); the read stops past it and the answer is an "oversized answer" failure (bodies are asked for uncompressed, and a compressed one is refused, so this bounds what is held)."""
    max_answer_chars: int = 8192
    """Longest answer text accepted, characters; a longer one is an "oversized answer" failure, never parsed or cached (256 tokens of English are about 1,000 characters)."""

    def __post_init__(self) -> None:
        checks = {
            "timeout_s": self.timeout_s > 0,
            "max_retries": isinstance(self.max_retries, int) and self.max_retries >= 0,
            "initial_backoff_s": self.initial_backoff_s >= 0,
            "max_backoff_s": self.max_backoff_s >= self.initial_backoff_s,
            "max_concurrency": isinstance(self.max_concurrency, int) and self.max_concurrency >= 1,
            "temperature": 0.0 <= self.temperature <= 2.0,
            "max_tokens": isinstance(self.max_tokens, int) and self.max_tokens >= 1,
            "price_per_1k_prompt_tokens_usd": self.price_per_1k_prompt_tokens_usd >= 0,
            "price_per_1k_completion_tokens_usd": self.price_per_1k_completion_tokens_usd >= 0,
            "max_response_bytes": isinstance(self.max_response_bytes, int) and self.max_response_bytes >= 1024,
            "max_answer_chars": isinstance(self.max_answer_chars, int) and 1 <= self.max_answer_chars <= self.max_response_bytes,
        }
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"ChatClientConfig.{name} is out of range: {getattr(self, name)!r}")
        if not self.base_url.startswith(("http://", "https://")):
            raise ConfigError(f"ChatClientConfig.base_url must be an http(s) URL, got {self.base_url!r}")
        if not self.model:
            raise ConfigError("ChatClientConfig.model must name a model, got ''")
        if self.image_detail not in (None, "low", "high", "auto"):
            raise ConfigError(f"ChatClientConfig.image_detail must be None, low, high or auto, got {self.image_detail!r}")


@dataclass
class ChatReply:
    """One answer."""

    text: str
    """The model's reply ("" when it sent no content)."""
    prompt_tokens: int
    """Prompt tokens the request spent (for a cached reply: what the original request spent)."""
    completion_tokens: int
    """Completion tokens, likewise."""
    cached: bool
    """True when the answer came from the response cache and no request was sent."""


@dataclass
class ChatRequest:
    """One request for `chat_many`."""

    prompt: Union[RenderedPrompt, str]
    """A rendered prompt file, or a plain question string."""
    images: Sequence[np.ndarray] = ()
    """RGB uint8 H x W x 3 images attached to the question."""
    role: str = "caption"
    """Who asks (caption, background, consensus, rag_recaption, relation): the key of usage.by_role."""


class ChatEndpointError(RuntimeError):
    """The endpoint failed after all retries (or refused the request); the message names endpoint, model and status."""

    def __init__(self, message: str, kind: str = "invalid reply") -> None:
        super().__init__(message)
        self.kind = kind
        """What went wrong, for counting: 'HTTP <status>', 'timeout', 'unreachable', 'not a chat completion',
        'invalid reply', 'oversized answer'."""


class OversizedAnswer(ChatEndpointError):
    """The answer passed a size limit (its HTTP body `max_response_bytes`, or its text `max_answer_chars`);
    it was not parsed, cached or returned, and it is not retried (the same question gets the same answer)."""

    def __init__(self, message: str, kind: str = "oversized answer") -> None:
        super().__init__(message, kind)


class _UnreadBody(Exception):
    """Raised from inside the HTTP client when a response body is not read to the end (too large, or
    compressed although an uncompressed one was asked for). Not an openai or httpx error, so the
    openai package neither retries it nor wraps it: it reaches `ChatClient._send` as it is."""

    def __init__(self, message: str, oversized: bool):
        super().__init__(message)
        self.oversized = oversized


def _capped_http_client(openai_module, limit: int):
    """openai's default HTTP client, whose every response body (answers and error bodies alike)
    is refused past `limit` bytes: at once when Content-Length says so, else while it is read."""
    import httpx2  # the openai package's HTTP library

    class _CappedStream(httpx2.SyncByteStream):
        def __init__(self, inner):
            self._inner = inner

        def __iter__(self):
            seen = 0
            for chunk in self._inner:
                seen += len(chunk)
                if seen > limit:
                    raise _UnreadBody(f"the response body passed {limit} bytes (max_response_bytes)", oversized=True)
                yield chunk

        def close(self) -> None:
            self._inner.close()

    def cap(response) -> None:
        encoding = response.headers.get("content-encoding", "identity").strip().lower()
        if encoding not in ("", "identity"):
            raise _UnreadBody(f"the response body is {encoding}-encoded although an uncompressed one was asked for",
                              oversized=False)
        length = response.headers.get("content-length", "").strip()
        if length.isdigit() and int(length) > limit:
            raise _UnreadBody(f"the response body is {int(length)} bytes, more than {limit} (max_response_bytes)",
                              oversized=True)
        response.stream = _CappedStream(response.stream)

    return openai_module.DefaultHttpxClient(event_hooks={"response": [cap]})


def _checked_image(rgb: np.ndarray) -> np.ndarray:
    array = np.asarray(rgb)
    if array.ndim != 3 or array.shape[2] != 3 or array.dtype != np.uint8 or 0 in array.shape:
        raise ValueError(f"images must be non-empty H x W x 3 uint8 RGB, got {array.shape} {array.dtype}")
    return array


def image_data_url(rgb: np.ndarray) -> str:
    """An RGB uint8 image as a data:image/png;base64 URL (lossless, so the server sees these exact pixels)."""
    array = _checked_image(rgb)
    ok, png = cv2.imencode(".png", cv2.cvtColor(array, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"could not PNG-encode an image of shape {array.shape}")
    return "data:image/png;base64," + base64.b64encode(png.tobytes()).decode("ascii")


def _openai_client(config: ChatClientConfig, api_key: str):
    """An openai.OpenAI whose backoff delays come from the config.

    openai retries on its own but fixes the backoff (0.5 s doubling to 8 s) in module
    constants; overriding its `_calculate_retry_timeout` is the narrowest change. A server's
    Retry-After (or retry-after-ms) is honoured first, as openai does. Our delays carry no
    random jitter, so a run's timing does not depend on an unseeded generator.
    """
    try:
        import openai
    except ImportError as exc:
        raise ImportError(
            f"the OpenAI-compatible chat client needs the openai package ({exc.name} is missing): "
            "pip install 'rag3dsg[backend]'"
        ) from exc
    initial, ceiling = config.initial_backoff_s, config.max_backoff_s

    class _ConfiguredBackoffOpenAI(openai.OpenAI):
        def _calculate_retry_timeout(self, remaining_retries, options, response_headers=None):
            retry_after = self._parse_retry_after_header(response_headers)
            if retry_after is not None and 0 < retry_after <= 120:
                return retry_after
            retries_done = options.get_max_retries(self.max_retries) - remaining_retries
            return min(initial * 2.0 ** min(retries_done, 60), ceiling)

    if not hasattr(openai.OpenAI, "_calculate_retry_timeout"):
        log.warning("openai %s has no _calculate_retry_timeout: its own backoff delays apply", openai.__version__)
    return _ConfiguredBackoffOpenAI(
        api_key=api_key, base_url=config.base_url, timeout=config.timeout_s, max_retries=config.max_retries,
        default_headers={"Accept-Encoding": "identity"},
        http_client=_capped_http_client(openai, config.max_response_bytes),
    )


class ChatClient:
    """Chat completions with images, retries, a concurrency limit, a response cache and usage counts."""

    def __init__(self, config: Optional[ChatClientConfig] = None):
        self.config = config or ChatClientConfig()
        env = self.config.api_key_env
        if env is None:
            api_key = NO_KEY_PLACEHOLDER
        else:
            api_key = os.environ.get(env, "")
            if not api_key:
                raise ConfigError(
                    f"no API key: the environment variable {env!r} is unset or empty "
                    f"(set it, or set api_key_env to None for a server that needs no key)"
                )
        self._secret = api_key if env is not None else None
        self._client = _openai_client(self.config, api_key)
        # A stored answer holds at most max_answer_chars (UTF-8 and JSON escapes: 6 bytes each) and a few fields.
        cache_limit = 6 * self.config.max_answer_chars + 65_536
        self._cache = ResponseCache(Path(self.config.cache_dir), max_bytes=cache_limit) if self.config.cache_dir else None
        self._slots = threading.BoundedSemaphore(self.config.max_concurrency)
        self._lock = threading.Lock()
        self._usage = ProviderUsage()

    @property
    def name(self) -> str:
        """Provider name: "openai:<model>" (an OpenAI-compatible endpoint, whoever serves it)."""
        return f"openai:{self.config.model}"

    def __repr__(self) -> str:
        return f"ChatClient(base_url={self.config.base_url!r}, model={self.config.model!r})"

    @property
    def usage(self) -> ProviderUsage:
        """A snapshot: calls (cached ones included), cached calls, tokens and cost actually spent, calls per role."""
        with self._lock:
            u = self._usage
            return ProviderUsage(u.calls, u.cached_calls, u.prompt_tokens, u.completion_tokens, u.cost_usd, dict(u.by_role))

    def provenance(self) -> dict[str, Any]:
        """What a run records about this endpoint (no credential)."""
        c = self.config
        return {"provider": self.name, "base_url": c.base_url, "model": c.model, "temperature": c.temperature,
                "max_tokens": c.max_tokens, "image_detail": c.image_detail}

    def chat(
        self,
        prompt: Union[RenderedPrompt, str],
        images: Sequence[np.ndarray] = (),
        role: str = "caption",
    ) -> ChatReply:
        """Ask one question (with images attached to it) and return the answer, from the cache when possible.

        Raises ChatEndpointError when the endpoint fails or refuses, or its reply is not a chat
        completion (not JSON, or `choices` / `content` of another type); OversizedAnswer (one of
        them) when the answer is over `max_response_bytes` or `max_answer_chars`.
        """
        rendered = RenderedPrompt.inline(prompt) if isinstance(prompt, str) else prompt
        images = [_checked_image(image) for image in images]
        turns = self._turns(rendered)
        key = None
        if self._cache is not None:
            key = request_key(
                model=self.config.model, turns=turns, images=images, temperature=self.config.temperature,
                max_tokens=self.config.max_tokens, prompt=rendered.name, prompt_version=rendered.version,
                extra={"image_detail": self.config.image_detail},
            )
            hit = self._cache.get(key)
            if hit is not None and len(hit.text) <= self.config.max_answer_chars:  # an older, longer one is asked again
                self._count(role, 0, 0, cached=True)
                return ChatReply(hit.text, hit.prompt_tokens, hit.completion_tokens, cached=True)
        messages = self._messages(turns, [image_data_url(image) for image in images])
        with self._slots:
            completion = self._send(messages, role)
        text, prompt_tokens, completion_tokens = self._reply_parts(completion, role)
        self._count(role, prompt_tokens, completion_tokens, cached=False)
        if len(text) > self.config.max_answer_chars:
            raise OversizedAnswer(self._scrub(
                f"{role} request to {self.config.base_url} (model {self.config.model}) answered {len(text)} characters, "
                f"more than {self.config.max_answer_chars} (max_answer_chars); the answer was dropped"))
        if self._cache is not None and key is not None and text.strip():  # an empty answer is asked again next run
            self._cache.put(key, CachedAnswer(text, prompt_tokens, completion_tokens, self.config.model,
                                              rendered.name, rendered.version, role))
        return ChatReply(text, prompt_tokens, completion_tokens, cached=False)

    def chat_many(self, requests: Sequence[ChatRequest]) -> list[ChatReply]:
        """Answer several requests, at most max_concurrency at once; replies are in the requests' order."""
        if not requests:
            return []
        workers = min(self.config.max_concurrency, len(requests))
        with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="chat") as pool:
            futures = [pool.submit(self.chat, r.prompt, r.images, r.role) for r in requests]
            return [f.result() for f in futures]

    def _turns(self, prompt: RenderedPrompt) -> list[dict[str, Any]]:
        """The conversation as (role, text) turns; the question is the turn marked "question"."""
        turns: list[dict[str, Any]] = []
        for user, assistant in prompt.examples:
            turns += [{"role": "user", "text": user}, {"role": "assistant", "text": assistant}]
        turns.append({"role": "user", "text": prompt.user, "question": True})
        turns += [{"role": role, "text": text} for role, text in prompt.followups]
        if prompt.system:
            if self.config.system_role:
                turns.insert(0, {"role": "system", "text": prompt.system})
            else:
                turns[0] = {**turns[0], "text": prompt.system + "\n\n" + turns[0]["text"]}
        return turns

    def _messages(self, turns: list[dict[str, Any]], data_urls: list[str]) -> list[dict[str, Any]]:
        messages = []
        for turn in turns:
            if turn.get("question") and data_urls:
                parts: list[dict[str, Any]] = [{"type": "text", "text": turn["text"]}]
                for url in data_urls:
                    image_url: dict[str, Any] = {"url": url}
                    if self.config.image_detail is not None:
                        image_url["detail"] = self.config.image_detail
                    parts.append({"type": "image_url", "image_url": image_url})
                messages.append({"role": turn["role"], "content": parts})
            else:
                messages.append({"role": turn["role"], "content": turn["text"]})
        return messages

    def _send(self, messages: list[dict[str, Any]], role: str):
        import openai

        try:
            return self._client.chat.completions.create(
                model=self.config.model, messages=messages, temperature=self.config.temperature,
                max_tokens=self.config.max_tokens,
            )
        except openai.APIStatusError as exc:
            detail, kind = f"HTTP {exc.status_code}: {_short(str(exc))}", f"HTTP {exc.status_code}"
        except openai.APITimeoutError:
            detail, kind = f"no answer within {self.config.timeout_s} s", "timeout"
        except openai.APIConnectionError as exc:
            detail, kind = f"connection failed: {_short(str(exc.__cause__ or exc))}", "unreachable"
        except _UnreadBody as exc:
            message = (f"{role} request to {self.config.base_url} (model {self.config.model}): {exc}; "
                       "the answer was dropped unread")
            if exc.oversized:
                raise OversizedAnswer(self._scrub(message), "oversized answer") from None
            raise ChatEndpointError(self._scrub(message), "invalid reply") from None
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:  # a body that is not JSON
            detail = f"the reply is not a chat completion ({type(exc).__name__}: {_short(str(exc), 120)})"
            raise ChatEndpointError(self._scrub(f"{role} request to {self.config.base_url} "
                                                f"(model {self.config.model}): {detail}"), "not a chat completion") from None
        except openai.APIError as exc:  # e.g. APIResponseValidationError
            detail, kind = f"{type(exc).__name__}: {_short(str(exc))}", "invalid reply"
        message = (f"{role} request to {self.config.base_url} (model {self.config.model}) failed "
                   f"after {self.config.max_retries} retries or was refused: {detail}")
        raise ChatEndpointError(self._scrub(message), kind) from None

    def _reply_parts(self, completion: Any, role: str) -> tuple[str, int, int]:
        """The answer text and token counts of a reply, checked: the openai package builds its reply
        objects without validating them, so a body that is not a chat completion (a list, `choices`
        a string, `content` a number) arrives as whatever it was. That is a ChatEndpointError; token
        counts that are not counts are 0; a lone surrogate (an escape JSON allows) becomes U+FFFD,
        so the text can be sent back in a corrective turn."""
        choices = getattr(completion, "choices", None)
        text: object = ""  # no choice at all is an empty answer
        problem = None
        if not isinstance(choices, list):
            problem = f"it is {type(completion).__name__}" if choices is None else f"choices is {type(choices).__name__}"
        elif choices:
            message = getattr(choices[0], "message", None)
            if not hasattr(message, "content"):
                problem = f"choices[0].message is {type(message).__name__}"
            else:
                text = "" if message.content is None else message.content
                problem = None if isinstance(text, str) else f"content is {type(text).__name__}"
        if problem is not None or not isinstance(text, str):
            raise ChatEndpointError(self._scrub(f"{role} request to {self.config.base_url} (model {self.config.model}): "
                                                f"the reply is not a chat completion ({problem})"), "not a chat completion")
        usage = getattr(completion, "usage", None)
        tokens = [getattr(usage, name, 0) for name in ("prompt_tokens", "completion_tokens")]
        prompt_tokens, completion_tokens = (t if isinstance(t, int) and not isinstance(t, bool) and t >= 0 else 0
                                            for t in tokens)
        return _LONE_SURROGATE.sub("\ufffd", text), prompt_tokens, completion_tokens

    def _scrub(self, text: str) -> str:
        return text.replace(self._secret, "***") if self._secret else text

    def _count(self, role: str, prompt_tokens: int, completion_tokens: int, cached: bool) -> None:
        c = self.config
        cost = (prompt_tokens * c.price_per_1k_prompt_tokens_usd + completion_tokens * c.price_per_1k_completion_tokens_usd) / 1000.0
        with self._lock:
            u = self._usage
            u.calls += 1
            u.cached_calls += int(cached)
            u.prompt_tokens += prompt_tokens
            u.completion_tokens += completion_tokens
            u.cost_usd += cost
            u.by_role[role] = u.by_role.get(role, 0) + 1


_LONE_SURROGATE = re.compile("[\ud800-\udfff]")


def _short(text: str, limit: int = 300) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."
