"""The grasp grammar as a small, batched state machine over token ids.

    <|contact_start|> (<link> <pos> <pos> <pos> [<patch>])* <|contact_end|>     (no link twice)
    <|action_start|> <action_bin> × D <|action_end|> <|im_end|>

(w/o-ER models: the action part only; ``<patch>`` only for a model with contact patches, whose
``GrammarIds.patches`` are then its patch tokens: one follows every contact's position.
``actions_first``: the action block comes first and the contact block after it, then
``<|im_end|>``.)
``allowed()`` gives, for every row of a batch, the set of
tokens that keep the sequence parseable; masking the logits with it before sampling makes every
sampled sequence parse, whatever the weights. ``require_positions=False`` also admits link-only
contacts (the tokenizer's position-dropout form).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from transformers import LogitsProcessor

from dexter_lm.modeling.processing_dexter import GrammarIds

# states (PATCH: after a contact's position, in a model with contact patches; BEFORE_CONTACTS:
# after the action block of an actions-first answer)
START, CONTACTS, AFTER_LINK, POS1, POS2, AFTER_CONTACTS, ACTIONS, AFTER_ACTIONS, END_TURN, DONE = (
    range(10)
)
PATCH = 10
BEFORE_CONTACTS = 11
# token classes
OTHER, C_START, C_END, A_START, A_END, LINK, POS, ACT, IM_END, PATCH_TOKEN = range(10)


class GraspGrammar:
    """Per-row parser state for a batch of B sequences of the answer."""

    def __init__(
        self,
        ids: GrammarIds,
        vocab_size: int,
        action_dim: int,
        batch_size: int,
        *,
        with_contacts: bool = True,
        require_positions: bool = True,
        min_contacts: int = 1,
        max_contacts: int | None = None,
        actions_first: bool = False,
        device: torch.device | str = "cpu",
    ) -> None:
        self.ids = ids
        self.actions_first = bool(actions_first) and with_contacts
        self.vocab_size = int(vocab_size)
        self.action_dim = int(action_dim)
        self.with_contacts = with_contacts
        self.require_positions = require_positions
        self.min_contacts = int(min_contacts) if with_contacts else 0
        self.max_contacts = len(ids.links) if max_contacts is None else int(max_contacts)
        if not 1 <= self.min_contacts <= self.max_contacts and with_contacts:
            raise ValueError(
                f"max_contacts: {max_contacts} must be >= min_contacts ({min_contacts}) >= 1"
            )
        self.device = torch.device(device)
        cls = torch.full((self.vocab_size,), OTHER, dtype=torch.long)
        for tok, c in (
            (ids.contact_start, C_START),
            (ids.contact_end, C_END),
            (ids.action_start, A_START),
            (ids.action_end, A_END),
            (ids.im_end, IM_END),
        ):
            cls[tok] = c
        cls[list(ids.links)] = LINK
        cls[list(ids.pos_bins)] = POS
        cls[list(ids.action_bins)] = ACT
        cls[list(ids.patches)] = PATCH_TOKEN
        self.with_patches = bool(ids.patches)
        self.token_class = cls.to(self.device)
        self.link_index = torch.full((self.vocab_size,), -1, dtype=torch.long)
        self.link_index[list(ids.links)] = torch.arange(len(ids.links))
        self.link_index = self.link_index.to(self.device)
        self.link_ids = torch.tensor(ids.links, dtype=torch.long, device=self.device)
        self.link_mask = torch.zeros(self.vocab_size, dtype=torch.bool, device=self.device)
        self.link_mask[self.link_ids] = True

        def mask(*token_sets: Sequence[int]) -> torch.Tensor:
            m = torch.zeros(self.vocab_size, dtype=torch.bool)
            for s in token_sets:
                m[list(s)] = True
            return m

        links, pos, acts = ids.links, ids.pos_bins, ids.action_bins
        after_link = mask(pos) if require_positions else mask(pos, links, [ids.contact_end])
        first = ids.contact_start if with_contacts and not self.actions_first else ids.action_start
        self.state_masks = torch.stack(
            [
                mask([first]),  # START
                mask(links, [ids.contact_end]),  # CONTACTS
                after_link,  # AFTER_LINK
                mask(pos),  # POS1
                mask(pos),  # POS2
                mask([ids.action_start]),  # AFTER_CONTACTS
                mask(acts),  # ACTIONS
                mask([ids.action_end]),  # AFTER_ACTIONS
                mask([ids.im_end]),  # END_TURN
                mask([ids.pad]),  # DONE: padding until the batch finishes
                mask(ids.patches),  # PATCH
                mask([ids.contact_start]),  # BEFORE_CONTACTS
            ]
        ).to(self.device)
        self.reset(batch_size)

    def reset(self, batch_size: int) -> None:
        b = int(batch_size)
        self.state = torch.full((b,), START, dtype=torch.long, device=self.device)
        self.used = torch.zeros((b, len(self.ids.links)), dtype=torch.bool, device=self.device)
        self.n_contacts = torch.zeros(b, dtype=torch.long, device=self.device)
        self.n_actions = torch.zeros(b, dtype=torch.long, device=self.device)

    @property
    def batch_size(self) -> int:
        return int(self.state.shape[0])

    @property
    def done(self) -> torch.Tensor:
        return self.state == DONE

    @property
    def actions_done(self) -> torch.Tensor:
        """(B,) bool: the last action bin is written (in a contacts-first answer, the rest of
        the answer is then forced)."""
        if self.actions_first:
            return (self.state != START) & (self.state != ACTIONS)
        return (self.state == AFTER_ACTIONS) | (self.state == END_TURN) | (self.state == DONE)

    @property
    def rest_forced(self) -> torch.Tensor:
        """(B,) bool: every token left is forced (:attr:`forced_rest`): the last action bin
        is written, or in an actions-first answer the contact block is closed."""
        if self.actions_first:
            return (self.state == END_TURN) | (self.state == DONE)
        return self.actions_done

    @property
    def forced_rest(self) -> list[int]:
        """The tokens that end an answer once :attr:`rest_forced` holds for every row."""
        if self.actions_first:
            return [self.ids.im_end]
        return [self.ids.action_end, self.ids.im_end]

    def allowed(self) -> torch.Tensor:
        """(B, V) bool: the tokens each row may take next."""
        m = self.state_masks[self.state].clone()  # (B, V)
        in_contacts = (self.state == CONTACTS) | (self.state == AFTER_LINK)
        # a link already used is never allowed again
        used_ids = m[:, self.link_ids] & ~(self.used & in_contacts[:, None])
        m[:, self.link_ids] = used_ids
        short = (self.state == CONTACTS) & (self.n_contacts < self.min_contacts)
        m[short, self.ids.contact_end] = False
        full = (self.state == CONTACTS) & (self.n_contacts >= self.max_contacts)
        m[full[:, None] & self.link_mask[None]] = False
        return m

    def step(self, tokens: torch.Tensor) -> None:
        """Advance every row by its token (B,); a token the grammar forbids is a ValueError."""
        tokens = tokens.to(self.device).long()
        ok = self.allowed().gather(1, tokens[:, None])[:, 0]
        if not bool(ok.all()):
            r = int((~ok).nonzero()[0, 0])
            raise ValueError(
                f"tokens: id {int(tokens[r])} not allowed in row {r} (grammar state "
                f"{int(self.state[r])}, {int(self.n_contacts[r])} contacts, "
                f"{int(self.n_actions[r])} action bins)"
            )
        c = self.token_class[tokens]
        s = self.state
        new = s.clone()
        is_link = c == LINK
        rows = is_link.nonzero()[:, 0]
        if len(rows):
            self.used[rows, self.link_index[tokens[rows]]] = True
            self.n_contacts[rows] += 1
        new[is_link] = AFTER_LINK
        new[(c == C_START)] = CONTACTS
        new[(c == C_END)] = END_TURN if self.actions_first else AFTER_CONTACTS
        pos = c == POS
        new[pos & (s == AFTER_LINK)] = POS1
        new[pos & (s == POS1)] = POS2
        new[pos & (s == POS2)] = PATCH if self.with_patches else CONTACTS
        new[c == PATCH_TOKEN] = CONTACTS
        new[c == A_START] = ACTIONS
        act = c == ACT
        self.n_actions[act] += 1
        new[act & (self.n_actions >= self.action_dim)] = AFTER_ACTIONS
        new[c == A_END] = BEFORE_CONTACTS if self.actions_first else END_TURN
        new[(c == IM_END) | (s == DONE)] = DONE
        self.state = new

    def force(self, tokens: Sequence[int]) -> None:
        """Feed the same token sequence to every row (a steering prefix)."""
        for t in tokens:
            self.step(torch.full((self.batch_size,), int(t), dtype=torch.long))


class GraspGrammarLogitsProcessor(LogitsProcessor):
    """The grammar as an HF ``LogitsProcessor`` for ``model.generate(...)``.

    ``prompt_length``: length of the prompt in ``input_ids``; everything after it is the answer.
    Forbidden tokens get -inf.
    """

    def __init__(self, grammar: GraspGrammar, prompt_length: int) -> None:
        self.grammar = grammar
        self.prompt_length = int(prompt_length)
        self.consumed = 0

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.Tensor:
        if self.grammar.batch_size != input_ids.shape[0] and self.consumed == 0:
            self.grammar.reset(input_ids.shape[0])
        new = input_ids[:, self.prompt_length + self.consumed :]
        for j in range(new.shape[1]):
            self.grammar.step(new[:, j])
        self.consumed += new.shape[1]
        allowed = self.grammar.allowed().to(scores.device)
        return scores.masked_fill(~allowed, float("-inf"))
