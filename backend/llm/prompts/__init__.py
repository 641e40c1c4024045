"""The prompt files (*.txt) of the OpenAI-compatible providers; read them with backend.llm.prompt_files."""
