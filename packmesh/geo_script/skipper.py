"""A model of gmsh's block skipper, the character scanner that passes over a false ``If``, an
empty ``For`` and a ``Macro`` body (``skip``/``skipTest`` in ``src/parser/Gmsh.l``)."""

from __future__ import annotations

import re

from .lexer import MAX_STRING


def _is_alpha(ch: str) -> bool:
    return ("a" <= ch <= "z") or ("A" <= ch <= "Z") or ch == "_"


class _Scanner:
    """The state of one scan: the position ``i``, the previous character and the nesting count."""

    def __init__(self, text: str, pos: int, skip: str | None, until: str, until2: str | None, sub2: int,
                 budget: list[int] | None):
        self.text, self.n, self.i = text, len(text), pos
        self.skip, self.until, self.until2, self.sub2, self.budget = skip, until, until2, sub2, budget
        self.special = re.compile("[/\"'" + re.escape("".join({w[0] for w in (skip, until, until2) if w})) + "]")
        self.l_max = max(len(w) for w in (skip, until, until2) if w)
        self.nb_skip, self.prev = 0, ""

    def getc(self) -> str:
        if self.i >= self.n:
            return ""
        self.i += 1
        return self.text[self.i - 1]

    def past(self, end_char: str) -> None:  # parsestring: stops after MAX_STRING characters and one more
        j = self.text.find(end_char, self.i)
        j = self.n if j < 0 else j
        self.i = self.i + MAX_STRING + 1 if j - self.i > MAX_STRING else min(j + 1, self.n)

    def past_text(self, end: str, step: int) -> None:  # skipcomments ("*/") and skipline ("\n")
        j = self.text.find(end, self.i)
        self.i = self.n if j < 0 else j + step

    def next_word_start(self) -> str | int:
        """Move to the next character that may start one of the words and return it; or return
        where the scan ends (``len(text)``, or -1 when the budget runs out)."""
        text, n = self.text, self.n
        until, skip, until2 = self.until, self.skip, self.until2
        while True:
            m = self.special.search(text, self.i)
            if self.budget is not None:  # charge the characters jumped, and a step as much as 10 of them
                self.budget[0] -= 10 + (m.start() if m else n) - self.i
                if self.budget[0] < 0:
                    return -1
            if m is None:
                return n
            if m.start() > self.i:  # plain characters: only the last one matters, as the previous character
                self.prev = text[m.start() - 1]
                self.i = m.start()
            c0 = self.getc()
            if c0 == "/":
                c1 = self.getc()
                if c1 == "*":
                    self.past_text("*/", 2)
                elif c1 == "/":
                    self.past_text("\n", 1)
                elif c1:
                    self.i -= 1
            if c0 in "\"'":
                self.past(c0)
            if not self.prev or not _is_alpha(self.prev):
                if c0 == until[0] or (skip and c0 == skip[0]) or (until2 and not self.nb_skip and c0 == until2[0]):
                    return c0
            self.prev = c0

    def window(self, c0: str) -> tuple[str, int, str]:
        """The characters gmsh compares from ``c0`` on: (window, its length, the character after)."""
        chars = [c0]
        length = self.l_max
        eol = False
        for k in range(1, self.l_max):
            ch = self.getc()
            if not ch:
                length = k
                eol = True
                break
            if self.until2 is not None and ch == "\n":  # skipTest stops its window at a line end
                self.i -= 1
                length = k
                eol = True
                break
            chars.append(ch)
        if eol and self.until2 is not None:
            nxt = ""
        else:
            nxt = self.text[self.i] if self.i < self.n else ""
        return "".join(chars), length, nxt

    def compare(self, window: str, length: int, nxt: str) -> int | None:
        """Where the scan stops if ``window`` ends the block; otherwise None, past the window."""
        until, skip, until2, sub2 = self.until, self.skip, self.until2, self.sub2

        def ends(word: str) -> bool:
            return window.startswith(word) and not _is_alpha(window[len(word)] if len(word) < length else nxt)

        if until2 is not None and not self.nb_skip:
            if ends(until2):
                return self.i - length  # before ElseIf
            if window[:sub2] == until2[:sub2] and (len(window) == sub2 or not _is_alpha(window[sub2])):
                return self.i - (length - sub2)  # after Else
        if ends(until):
            if until2 is not None:
                self.i -= length - len(until)
            if not self.nb_skip:
                return self.i
            self.nb_skip -= 1
        elif skip and ends(skip):
            self.nb_skip += 1
        else:
            self.i -= max(0, length - 2)  # gmsh puts back all but the first two characters
        return None


def skip_end(text: str, pos: int, skip: str | None, until: str, until2: str | None = None,
             sub2: int = 0, budget: list[int] | None = None) -> int:
    """Where gmsh's block skipper (``skip``/``skipTest`` in Gmsh.l) stops when started at ``pos``.

    A faithful model of that character scanner, including the characters it swallows while
    comparing a word; returns the offset at which gmsh's lexer goes on (``len(text)`` at the end).
    ``budget`` is a one-item list of the work the scan may still do (a character jumped counts 1,
    a step at a possible word 10); it is decremented, and the scan returns -1 when it runs out.
    """
    scan = _Scanner(text, pos, skip, until, until2, sub2, budget)
    while True:
        c0 = scan.next_word_start()
        if isinstance(c0, int):
            return c0
        stop = scan.compare(*scan.window(c0))
        if stop is not None:
            return stop
