"""The OpenAI-compatible chat client, its cache, prompt files and JSON answers, against a real local HTTP server."""

from __future__ import annotations

import logging
import threading
import time
import numpy as np
import pytest

from backend.llm import (
    PROMPT_NAMES,
    AnswerError,
    ChatClient,
    ChatClientConfig,
    ChatEndpointError,
    ChatRequest,
    RenderedPrompt,
    ask_json,
    extract_json_object,
    load_prompt,
    parse_answer,
    parse_caption,
)
from backend.llm.json_answers import ConsensusReply, RelationReply
from backend.llm.prompt_files import parse_prompt
from backend.types import INVALID_CAPTION, RELATIONS
from tests.doubles.openai_server import FakeOpenAIServer, Scripted, SeenRequest

SECRET = "sk-test-4f9a1c0e-not-a-real-key"
KEY_ENV = "RAG3DSG_TEST_CHAT_KEY"


@pytest.fixture
def api_key(monkeypatch: pytest.MonkeyPatch) -> str:
    monkeypatch.setenv(KEY_ENV, SECRET)
    return SECRET


@pytest.fixture
def server():
    with FakeOpenAIServer() as running:
        yield running


def make_client(server: FakeOpenAIServer, **overrides) -> ChatClient:
    settings = dict(base_url=server.base_url, model="test-model", api_key_env=KEY_ENV, max_retries=3, cache_dir=None,
                    initial_backoff_s=0.01, max_backoff_s=0.02, timeout_s=5.0)
    settings.update(overrides)
    return ChatClient(ChatClientConfig(**settings))


def test_every_prompt_file_parses_and_its_examples_fit_their_schema():
    for name in PROMPT_NAMES:
        template = load_prompt(name)
        assert template.version and template.user
    consensus = load_prompt("consensus")
    tags = [parse_answer(answer, ConsensusReply).object_tag for _, answer in consensus.examples]
    assert tags == ["sofa", "cabinet", "chair", "sofa", INVALID_CAPTION]
    relations = [parse_answer(answer, RelationReply).object_relation for _, answer in load_prompt("relation").examples]
    assert set(relations) <= set(RELATIONS) and len(set(relations)) == len(relations) == 6
    # $fields are filled, missing ones are named.
    assert "a desk" in load_prompt("rag_recaption").render(image_description="X.", context="a desk").user
    with pytest.raises(ValueError, match=r"\$context"):
        load_prompt("rag_recaption").render(image_description="X.")
    with pytest.raises(ValueError, match="version"):
        parse_prompt("broken", "=== user\nhello\n")
    with pytest.raises(ValueError, match="example assistant"):
        parse_prompt("broken", "version: 2\n=== example user\nq\n=== user\nhello\n")


@pytest.mark.parametrize(
    "text",
    [
        '{"object_relation": "a on b", "reason": "x"}',
        'Sure! Here is the answer:\n```json\n{"object_relation": "a on b", "reason": "x"}\n```',
        "The relation is {'object_relation': 'a on b', 'reason': 'x'} as asked.",
        '{"object_relation": "a on b", "reason": "x",}',
        "```\n{'object_relation': 'a on b', 'reason': 'x', 'extra': null,}\n```",
    ],
)
def test_json_answers_are_repaired(text: str):
    assert extract_json_object(text)["object_relation"] == "a on b"
    assert parse_answer(text, RelationReply) == RelationReply("a on b", "x")


def test_json_answers_that_cannot_be_used_raise_answer_error():
    with pytest.raises(AnswerError, match="no JSON object"):
        extract_json_object("a on b")
    with pytest.raises(AnswerError, match="object_relation must be one of"):
        parse_answer('{"object_relation": "beside", "reason": "x"}', RelationReply)
    with pytest.raises(AnswerError, match="RelationReply"):
        parse_answer('{"reason": "no relation field"}', RelationReply)
    assert parse_answer('{"object_relation": "None of these"}', RelationReply).object_relation == "none"
    assert parse_caption("The object is a red chair.\nIt has four legs.") == "a red chair"
    assert parse_caption("  ") == INVALID_CAPTION


def test_chat_sends_images_as_data_urls_and_the_key_as_bearer(server, api_key):
    rng = np.random.default_rng(7)
    images = [rng.integers(0, 256, (12, 17, 3), dtype=np.uint8), rng.integers(0, 256, (5, 9, 3), dtype=np.uint8)]
    server.push(Scripted(content="a blue mug", prompt_tokens=42, completion_tokens=4))
    client = make_client(server)
    reply = client.chat(load_prompt("caption").render(), images=images, role="caption")
    assert (reply.text, reply.prompt_tokens, reply.completion_tokens, reply.cached) == ("a blue mug", 42, 4, False)
    (seen,) = server.requests
    assert seen.path == "/v1/chat/completions"
    assert seen.headers["authorization"] == f"Bearer {SECRET}"
    assert seen.body["model"] == "test-model" and seen.body["temperature"] == 0
    assert [m["role"] for m in seen.messages] == ["system", "user"]
    decoded = seen.images()
    assert len(decoded) == 2
    for sent, received in zip(images, decoded):
        np.testing.assert_array_equal(sent, received)
    assert "middle of this picture" in seen.texts()[1]


def test_a_429_then_200_is_retried_and_a_500_too(server, api_key):
    server.push(Scripted(status=429), Scripted(status=500), Scripted(content="a lamp"))
    client = make_client(server)
    assert client.chat("name it").text == "a lamp"
    assert len(server.requests) == 3


def test_the_configured_backoff_doubles_between_retries(server, api_key):
    # openai's own backoff would wait 0.375-0.5 s, then 0.75-1 s.
    client = make_client(server, initial_backoff_s=0.05, max_backoff_s=1.0)
    server.push(Scripted(status=500), Scripted(status=502), Scripted(content="ok"))
    assert client.chat("x").text == "ok"
    first, second, third = (request.received_at for request in server.requests)
    assert second - first >= 0.045 and third - second >= 0.095
    assert third - first < 0.35


def test_retry_after_is_honoured(server, api_key):
    client = make_client(server)
    server.push(Scripted(status=429), Scripted(content="fast"))
    start = time.monotonic()
    client.chat("first")
    without_header = time.monotonic() - start
    server.push(Scripted(status=429, headers={"Retry-After": "1"}), Scripted(content="slow"))
    start = time.monotonic()
    assert client.chat("second").text == "slow"
    with_header = time.monotonic() - start
    assert without_header < 0.3
    assert with_header >= 0.95
    gap = server.requests[-1].received_at - server.requests[-2].received_at
    assert gap >= 0.95


def test_exhausted_retries_raise_a_clear_error_without_the_key(server, api_key):
    # The server echoes the key in its error body: the client must not pass it on.
    server.responder = lambda request: Scripted(status=503, error_message=f"overloaded for {request.headers['authorization']}")
    client = make_client(server, max_retries=2)
    with pytest.raises(ChatEndpointError) as failure:
        client.chat("anything", role="relation")
    message = str(failure.value)
    assert "HTTP 503" in message and server.base_url in message and "test-model" in message and "relation" in message
    assert SECRET not in message
    assert len(server.requests) == 3


def test_a_missing_key_is_named_by_its_variable(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv(KEY_ENV, raising=False)
    with pytest.raises(ValueError, match=KEY_ENV):
        ChatClient(ChatClientConfig(api_key_env=KEY_ENV))
    with pytest.raises(ValueError, match="max_concurrency"):
        ChatClientConfig(max_concurrency=0)


def test_a_rerun_hits_the_cache_and_sends_nothing(server, api_key, tmp_path):
    image = np.full((4, 4, 3), 200, dtype=np.uint8)
    config = dict(cache_dir=str(tmp_path / "cache"))
    first = make_client(server, **config)
    server.responder = lambda request: Scripted(content=f"answer {len(server.requests)}", prompt_tokens=100)
    reply = first.chat("what is it?", images=[image])
    assert reply.text == "answer 1" and not reply.cached
    rerun = make_client(server, **config)
    again = rerun.chat("what is it?", images=[image])
    assert (again.text, again.cached, again.prompt_tokens) == ("answer 1", True, 100)
    assert len(server.requests) == 1
    usage = rerun.usage
    assert (usage.calls, usage.cached_calls, usage.prompt_tokens, usage.cost_usd) == (1, 1, 0, 0.0)
    # Any change in what decides the answer is a miss: one pixel, the question, the model.
    changed = image.copy()
    changed[0, 0, 0] = 201
    assert rerun.chat("what is it?", images=[changed]).text == "answer 2"
    assert rerun.chat("what is it now?", images=[image]).text == "answer 3"
    assert make_client(server, model="other", **config).chat("what is it?", images=[image]).text == "answer 4"
    # The base URL is not part of the key: the same model served elsewhere reuses the answers.
    with FakeOpenAIServer() as elsewhere:
        moved = make_client(elsewhere, **config)
        assert moved.chat("what is it?", images=[image]).cached and not elsewhere.requests
    stored = list((tmp_path / "cache").rglob("*.json"))
    assert len(stored) == 4
    assert all(SECRET not in path.read_text() for path in stored)


def test_a_prompt_version_change_misses_the_cache(server, api_key, tmp_path):
    client = make_client(server, cache_dir=str(tmp_path))
    prompt = RenderedPrompt(name="caption", version="1", system="s", user="u")
    client.chat(prompt)
    client.chat(prompt)
    client.chat(RenderedPrompt(name="caption", version="2", system="s", user="u"))
    assert len(server.requests) == 2


def test_concurrency_is_bounded_and_replies_keep_their_order(server, api_key):
    def echo_slowly(request: SeenRequest) -> Scripted:
        return Scripted(content="echo " + request.texts()[-1], delay_s=0.15)

    server.responder = echo_slowly
    client = make_client(server, max_concurrency=2)
    replies = client.chat_many([ChatRequest(f"q{i}", role="caption" if i % 2 else "relation") for i in range(6)])
    assert [r.text for r in replies] == [f"echo q{i}" for i in range(6)]
    assert server.max_active == 2
    assert client.usage.by_role == {"caption": 3, "relation": 3}
    # The limit holds for callers' own threads too, not only inside chat_many.
    server.max_active = 0
    threads = [threading.Thread(target=client.chat, args=(f"t{i}",)) for i in range(5)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert server.max_active == 2 and len(server.requests) == 11


def test_tokens_and_cost_are_counted(server, api_key):
    server.responder = lambda request: Scripted(prompt_tokens=1000, completion_tokens=250)
    client = make_client(server, price_per_1k_prompt_tokens_usd=0.5, price_per_1k_completion_tokens_usd=2.0)
    client.chat("a", role="caption")
    client.chat("b", role="consensus")
    usage = client.usage
    assert (usage.calls, usage.cached_calls, usage.prompt_tokens, usage.completion_tokens) == (2, 0, 2000, 500)
    assert usage.cost_usd == pytest.approx(2 * (0.5 + 0.5))
    assert usage.by_role == {"caption": 1, "consensus": 1}


def test_the_key_reaches_no_log_record(server, api_key, caplog, tmp_path):
    caplog.set_level(logging.DEBUG)
    server.push(Scripted(status=429), Scripted(content="not json"), Scripted(content="still not json"))
    client = make_client(server, cache_dir=str(tmp_path))
    answer = ask_json(client, load_prompt("relation"), RelationReply, fields={"objects_json": "{}"})
    assert not answer.ok
    server.push(Scripted(status=401, error_message=f"bad key {SECRET}"))
    with pytest.raises(ChatEndpointError):
        client.chat("x")
    assert caplog.records, "expected the retries and the failed answer to be logged"
    assert SECRET not in caplog.text
    assert SECRET not in repr(client.usage) and SECRET not in repr(client) and SECRET not in repr(client.config)
    assert all(request.headers["authorization"] == f"Bearer {SECRET}" for request in server.requests)


def test_malformed_json_is_retried_with_a_correction_then_reported(server, api_key):
    client = make_client(server)
    template = load_prompt("relation")
    server.push(Scripted(content="I think a is on b."), Scripted(content='```json\n{"object_relation": "a on b", "reason": "r"}\n```'))
    answer = ask_json(client, template, RelationReply, fields={"objects_json": '{"object1": {}, "object2": {}}'})
    assert answer.ok and answer.value == RelationReply("a on b", "r") and len(answer.raw) == 2
    retry = server.requests[-1]
    assert retry.messages[-2] == {"role": "assistant", "content": "I think a is on b."}
    assert "could not be used" in retry.messages[-1]["content"] and "no JSON object" in retry.messages[-1]["content"]
    server.push(Scripted(content="nope"), Scripted(content='{"object_relation": "under"}'))
    failed = ask_json(client, template, RelationReply, fields={"objects_json": "{}"})
    assert failed.value is None and "object_relation must be one of" in failed.error
    assert failed.raw == ["nope", '{"object_relation": "under"}']


def test_system_text_can_be_folded_into_the_first_user_turn(server, api_key):
    client = make_client(server, system_role=False)
    client.chat(load_prompt("consensus").render(captions_json="{}"), role="consensus")
    (seen,) = server.requests
    assert seen.messages[0]["role"] == "user"
    assert seen.messages[0]["content"].startswith(load_prompt("consensus").system)
    assert [m["role"] for m in seen.messages] == ["user", "assistant"] * 5 + ["user"]


def test_an_answer_over_the_size_limits_is_dropped_unread_never_retried_nor_cached(server, api_key, tmp_path):
    """Issue 14 (10): a 5 MB "word" passed into the graph (472 MB) and the cache (426 MB)."""
    from backend.llm.client import OversizedAnswer

    client = make_client(server, cache_dir=str(tmp_path / "cache"), max_response_bytes=65_536, max_answer_chars=2000)
    word = "x" * 5_000_000
    server.push(Scripted(content=word), Scripted(content=word, chunked=True), Scripted(content="y" * 3000))
    for question, why in (("sized", "more than 65536"), ("chunked", "passed 65536 bytes"), ("long text", "3000 characters")):
        with pytest.raises(OversizedAnswer, match=why) as failure:
            client.chat(question, role="caption")
        assert len(str(failure.value)) < 500 and "xxxxx" not in str(failure.value)
    assert client.usage.by_role == {"caption": 1}  # the long text's tokens were spent; the unread bodies' are unknown
    assert len(server.requests) == 3  # an oversized answer is not asked again: the same question gets the same answer
    assert all(request.headers.get("accept-encoding") == "identity" for request in server.requests)
    assert not list((tmp_path / "cache").rglob("*.json"))
    server.push(Scripted(content="a mug"))
    assert client.chat("then a normal one").text == "a mug"  # the client goes on


def test_a_compressed_body_is_refused_as_an_endpoint_error_and_an_oversized_error_body_too(server, api_key):
    from backend.llm.client import OversizedAnswer

    client = make_client(server, max_retries=0, max_response_bytes=65_536)
    server.push(Scripted(content="a mug", content_encoding="gzip"))
    with pytest.raises(ChatEndpointError, match="gzip-encoded") as failure:
        client.chat("compressed")
    assert not isinstance(failure.value, OversizedAnswer)
    server.push(Scripted(status=400, error_message="e" * 1_000_000))
    with pytest.raises(OversizedAnswer):
        client.chat("a huge error body")


def test_an_oversized_answer_already_in_an_old_cache_is_asked_again(server, api_key, tmp_path):
    from backend.llm.cache import CachedAnswer, ResponseCache

    client = make_client(server, cache_dir=str(tmp_path / "cache"), max_answer_chars=2000)
    server.push(Scripted(content="a chair"))
    client.chat("what is it?")
    (stored,) = (tmp_path / "cache").rglob("*.json")
    key = stored.stem
    ResponseCache(tmp_path / "cache").put(key, CachedAnswer("x" * 5000, 1, 1, "test-model", "inline", "", "caption"))
    server.push(Scripted(content="a chair"))
    reply = make_client(server, cache_dir=str(tmp_path / "cache"), max_answer_chars=2000).chat("what is it?")
    assert (reply.text, reply.cached, len(server.requests)) == ("a chair", False, 2)


def test_size_limits_are_checked():
    with pytest.raises(ValueError, match="max_answer_chars"):
        ChatClientConfig(max_answer_chars=0)
    with pytest.raises(ValueError, match="max_response_bytes"):
        ChatClientConfig(max_response_bytes=100)
