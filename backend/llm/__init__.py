"""OpenAI-compatible chat access for every VLM and LLM call: client, response cache, prompts, JSON answers.

The `openai` package is imported only when a ChatClient is built (pip install 'rag3dsg[backend]').
"""

from backend.llm.client import ChatClient, ChatClientConfig, ChatEndpointError, ChatReply, ChatRequest, image_data_url
from backend.llm.json_answers import AnswerError, JsonAnswer, ask_json, extract_json_object, parse_answer, parse_caption
from backend.llm.prompt_files import PROMPT_NAMES, PromptTemplate, RenderedPrompt, load_prompt, prompt_versions

__all__ = [
    "PROMPT_NAMES",
    "AnswerError",
    "ChatClient",
    "ChatClientConfig",
    "ChatEndpointError",
    "ChatReply",
    "ChatRequest",
    "JsonAnswer",
    "PromptTemplate",
    "RenderedPrompt",
    "ask_json",
    "extract_json_object",
    "image_data_url",
    "load_prompt",
    "parse_answer",
    "parse_caption",
    "prompt_versions",
]
