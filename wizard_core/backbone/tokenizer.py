"""A local word-level tokenizer for the tiny pi0.5, built offline with `tokenizers`.

The real pi0.5 uses the hub's PaliGemma tokenizer, which is unreachable here. The tiny model's
vocabulary covers every LIBERO task prompt plus pi0.5's state text
(`"Task: <prompt>, State: <0..255 bins>;\\nAction: "`, see lerobot's
Pi05PrepareStateTokenizerProcessorStep). Unknown words map to [UNK]; `check_prompt` rejects them.
"""

from __future__ import annotations

import re
from pathlib import Path

from wizard_core.errors import UserError

PAD, UNK, BOS = "[PAD]", "[UNK]", "[BOS]"
STATE_TEXT_WORDS = ["task", "state", "action", ":", ",", ";"] + [str(i) for i in range(256)]
_SPLIT = re.compile(r"\w+|[^\w\s]")


class PromptError(UserError, ValueError):
    pass


def words(text: str) -> list[str]:
    return _SPLIT.findall(text.lower().replace("_", " "))


def build_tokenizer(prompts: list[str]):
    """PreTrainedTokenizerFast over a word-level vocabulary of `prompts` + state text."""
    from tokenizers import Tokenizer, normalizers, pre_tokenizers
    from tokenizers.models import WordLevel
    from tokenizers.processors import TemplateProcessing
    from transformers import PreTrainedTokenizerFast

    vocab_words = sorted(set(STATE_TEXT_WORDS) | {w for p in prompts for w in words(p)})
    vocab = {PAD: 0, UNK: 1, BOS: 2}
    for w in vocab_words:
        vocab.setdefault(w, len(vocab))
    tok = Tokenizer(WordLevel(vocab=vocab, unk_token=UNK))
    tok.normalizer = normalizers.Sequence([normalizers.Replace("_", " "), normalizers.Lowercase()])
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [pre_tokenizers.Whitespace(), pre_tokenizers.Punctuation()]
    )
    tok.post_processor = TemplateProcessing(single=f"{BOS} $A", special_tokens=[(BOS, 2)])
    return PreTrainedTokenizerFast(
        tokenizer_object=tok, pad_token=PAD, unk_token=UNK, bos_token=BOS, padding_side="right"
    )


def load_tokenizer(path: str | Path):
    from transformers import PreTrainedTokenizerFast

    path = Path(path)
    if not (path / "tokenizer.json").is_file():
        raise FileNotFoundError(f"no tokenizer.json in {path}")
    return PreTrainedTokenizerFast.from_pretrained(str(path), local_files_only=True)


def check_prompt(tokenizer, prompt: str) -> None:
    """Raise PromptError naming the words the tokenizer cannot encode (they would become UNK)."""
    if not prompt.strip():
        raise PromptError("empty prompt")
    vocab = tokenizer.get_vocab()
    if UNK not in vocab:  # a real sub-word tokenizer (pretrained pi0.5) encodes anything
        return
    unknown = [w for w in words(prompt) if w not in vocab]
    if unknown:
        raise PromptError(
            f"prompt {prompt!r} has words outside the backbone tokenizer's vocabulary: {unknown}"
        )
