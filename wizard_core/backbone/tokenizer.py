"""A local tokenizer for the tiny pi0.5 that encodes any text, built offline with `tokenizers`.

The real pi0.5 uses the hub's PaliGemma tokenizer, which is unreachable here. The tiny model's
is a BPE trained on the words of every LIBERO task prompt plus pi0.5's state text
(`"Task: <prompt>, State: <0..255 bins>;\\nAction: "`, see lerobot's
Pi05PrepareStateTokenizerProcessorStep) until each of those words is one token, with byte
fallback: a word it never saw is spelled in characters (and a character outside its alphabet
in UTF-8 bytes), so every prompt encodes without [UNK]. `unseen_words` names the words a
prompt spells out (the tiny backbone never trained their embeddings); `check_prompt` rejects
empty prompts and, for a tokenizer that has one, prompts that would encode to its unknown token.
"""

from __future__ import annotations

import json
import re
import string
from pathlib import Path

from wizard_core.errors import UserError

PAD, UNK, BOS = "[PAD]", "[UNK]", "[BOS]"
STATE_TEXT_WORDS = ["task", "state", "action", ":", ",", ";"] + [str(i) for i in range(256)]
_SPLIT = re.compile(r"\w+|[^\w\s]")


class PromptError(UserError, ValueError):
    pass


def words(text: str) -> list[str]:
    return _SPLIT.findall(text.lower().replace("_", " "))


def build_tokenizer(prompts: list[str], vocab_size: int | None = None):
    """PreTrainedTokenizerFast: byte-fallback BPE whose vocabulary holds every word of `prompts`
    and of the state text as one token (deterministic: a sorted word list, one count each).
    `vocab_size`: pad the vocabulary with unused `<unusedN>` tokens to that size (the real
    pi0.5's 257,152, for a random-weight build of the real architecture)."""
    from tokenizers import Tokenizer, normalizers, pre_tokenizers
    from tokenizers.models import BPE
    from tokenizers.processors import TemplateProcessing
    from tokenizers.trainers import BpeTrainer
    from transformers import PreTrainedTokenizerFast

    corpus = sorted(set(STATE_TEXT_WORDS) | {w for p in prompts for w in words(p)})
    alphabet = sorted(set(string.ascii_lowercase + string.digits + string.punctuation) | {c for w in corpus for c in w})

    def fresh(model) -> Tokenizer:
        tok = Tokenizer(model)
        tok.normalizer = normalizers.Sequence([normalizers.Replace("_", " "), normalizers.Lowercase()])
        tok.pre_tokenizer = pre_tokenizers.Sequence([pre_tokenizers.Whitespace(), pre_tokenizers.Punctuation()])
        return tok

    trained = fresh(BPE(unk_token=UNK))
    trained.train_from_iterator(corpus, BpeTrainer(vocab_size=1 << 20, min_frequency=1, show_progress=False,
                                                   special_tokens=[PAD, UNK, BOS], initial_alphabet=alphabet))
    model = json.loads(trained.to_str())["model"]
    vocab = dict(model["vocab"])
    for b in range(256):  # byte fallback: any character outside the alphabet
        vocab.setdefault(f"<0x{b:02X}>", len(vocab))
    if vocab_size is not None:
        if vocab_size < len(vocab):
            raise ValueError(f"tokenizer vocab_size {vocab_size} is below the {len(vocab)} tokens the prompts need")
        for i in range(vocab_size - len(vocab)):
            vocab[f"<unused{i}>"] = len(vocab)
    merges = [tuple(m.split(" ")) if isinstance(m, str) else tuple(m) for m in model["merges"]]
    tok = fresh(BPE(vocab=vocab, merges=merges, unk_token=UNK, byte_fallback=True))
    split = [w for w in corpus if len(tok.encode(w, add_special_tokens=False).ids) != 1]
    if split:  # the trainer merges until no pair is left, so this would be a tokenizers change
        raise RuntimeError(f"tiny tokenizer: LIBERO words not single tokens: {split[:10]}")
    tok.post_processor = TemplateProcessing(single=f"{BOS} $A", special_tokens=[(BOS, vocab[BOS])])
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
    """Raise PromptError for an empty prompt, or one with words the tokenizer can only encode
    as its unknown token (a word-level vocabulary: the tiny backbones saved before byte fallback)."""
    if not prompt.strip():
        raise PromptError("empty prompt")
    unk = tokenizer.unk_token_id
    if unk is None:
        return
    unknown = [w for w in words(prompt) if unk in tokenizer(w, add_special_tokens=False)["input_ids"]]
    if unknown:
        raise PromptError(
            f"prompt {prompt!r} has words outside the backbone tokenizer's vocabulary: {unknown}"
        )


def unseen_words(tokenizer, prompt: str) -> list[str]:
    """Words of `prompt` the tiny tokenizer spells out in pieces (not one token): words its
    backbone never trained on. Empty for other tokenizers (sub-word by design)."""
    if "<0x00>" not in tokenizer.get_vocab():
        return []
    return [w for w in words(prompt) if len(tokenizer(w, add_special_tokens=False)["input_ids"]) != 1]
