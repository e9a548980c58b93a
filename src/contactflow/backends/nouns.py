"""Candidate object nouns from a task instruction.

``SpacyNounExtractor`` uses an installed English spaCy pipeline (noun chunks, their root lemma
and the chunk without determiners). ``BuiltinNounMatcher`` runs without spaCy: it lowercases and
tokenizes the text, splits it into chunks at function words (articles, prepositions, pronouns,
conjunctions) and at known manipulation verbs, and yields for each chunk the chunk itself and
its last word (English noun phrases are head-final: "the red cube" -> "red cube", "cube").
Colors and sizes are kept in the chunk but never yielded alone. ``noun_extractor()`` picks spaCy
when an English pipeline loads and otherwise the built-in matcher; its ``name`` says which ran.
"""

from __future__ import annotations

import re

from contactflow.core.errors import ContactFlowError, MissingWeightsError, ValidationError, require

FUNCTION_WORDS = frozenset("""
a an the this that these those my your his her its our their some any each every all both
to into onto in on at from off of with without by for over under above below behind beside between
next near inside outside through toward towards up down out away around across along
and or but then while until after before so it them him she he they we you i me us
is are be been being was were please can could should would will shall may might must
""".split())

VERBS = frozenset("""
pick place put move push pull lift grasp grab take set drop open close turn rotate slide stack
unstack insert remove pour wipe hold carry bring give hand throw press flip fold unfold hang
reach touch tap get make let go keep use try leave return transfer shift raise lower position
picks places puts moves pushes pulls lifts grasps grabs takes sets drops opens closes turns
rotates slides stacks inserts removes pours wipes holds carries brings picked placed put moved
pushed pulled lifted grasped grabbed taken dropped opened closed turned rotated
""".split())

MODIFIERS = frozenset("""
red green blue yellow orange purple pink black white gray grey brown small big large tiny little
left right top bottom front back middle other first second third last new old empty full
""".split())


class BuiltinNounMatcher:
    """Rule-based noun-phrase chunker (see the module docstring)."""

    name = "builtin"

    def nouns(self, text: str) -> list[str]:
        tokens = re.findall(r"[a-z][a-z0-9_\-]*", (text or "").lower())
        chunks, current = [], []
        for tok in tokens:
            if tok in FUNCTION_WORDS or tok in VERBS:
                if current:
                    chunks.append(current)
                current = []
            else:
                current.append(tok)
        if current:
            chunks.append(current)
        out: list[str] = []
        for chunk in chunks:
            while chunk and chunk[-1] in MODIFIERS:  # "the block on the left" -> no noun "left"
                chunk = chunk[:-1]
            if not chunk:
                continue
            for cand in (" ".join(chunk), chunk[-1]):
                if cand not in out:
                    out.append(cand)
        return out


class SpacyNounExtractor:
    """Noun chunks of an installed spaCy English pipeline.

    Args:
        model: pipeline name; default: the first installed ``en_*`` pipeline.

    Raises:
        MissingDependencyError: spaCy is not installed.
        MissingWeightsError: no English pipeline is installed.
    """

    def __init__(self, model: str | None = None):
        spacy = require("spacy", "nlp", "noun extraction with spaCy")
        installed = sorted(m for m in spacy.util.get_installed_models() if m.startswith("en_"))
        name = model or (installed[0] if installed else None)
        if name is None or (model is not None and model not in installed):
            raise MissingWeightsError(f"spaCy pipeline {model or 'en_core_web_sm'}", "the Python environment",
                                      "https://spacy.io/models/en", hint="pip install en_core_web_sm from its wheel")
        self.nlp = spacy.load(name)
        self.name = f"spacy:{name}"

    def nouns(self, text: str) -> list[str]:
        doc = self.nlp(text or "")
        out: list[str] = []
        for chunk in doc.noun_chunks:
            words = [t.lemma_.lower() for t in chunk if t.pos_ not in ("DET", "PRON")]
            for cand in (" ".join(words), chunk.root.lemma_.lower()):
                if cand and cand not in out:
                    out.append(cand)
        return out


def noun_extractor(prefer: str = "auto"):
    """The noun extractor to use: ``"spacy"``, ``"builtin"`` or ``"auto"`` (spaCy when an English
    pipeline loads, else the built-in matcher)."""
    if prefer not in ("auto", "spacy", "builtin"):
        raise ValidationError("noun_extractor", "'auto', 'spacy' or 'builtin'", repr(prefer))
    if prefer == "builtin":
        return BuiltinNounMatcher()
    try:
        return SpacyNounExtractor()
    except ContactFlowError:
        if prefer == "spacy":
            raise
        return BuiltinNounMatcher()
