"""Teachers (an LLM behind an OpenAI-compatible URL, or the offline rule teacher) and the labeler that asks them:
reply parsing, votes, and the factory that builds the teacher a run's settings name."""
