"""A default-deny check of gmsh ``.geo`` scripts, run before gmsh sees the file.

gmsh's script language can run programs (``SystemCall``), write files (``Save``, ``Printf > f``,
``CreateDir``), end the process (``Exit``) and build any command name from a string (``S2N``).
:func:`check` tokenizes a script exactly as gmsh's lexer (``src/parser/Gmsh.l``) does and accepts
it only if every token is on an allow-list of what a geometry needs. ``Include``/``Merge`` are
followed: a literal, double-quoted name inside the input's folder with a CAD, mesh or ``.geo``
suffix; an included script is itself checked.

Two features of gmsh's reader make it read some text differently from its own lexer, and both
are closed here:

* ``For``, ``Macro``/``Call``, ``Include``/``Merge`` remember and restore the *file position*,
  which gmsh reads line by line: after ``EndFor``, ``Return``, ``Call`` or ``Include`` gmsh goes
  on at the start of a line. So these statements must end their line (only blanks or a ``//``
  comment after them), and the line after a loop or macro header must not start inside a
  string or comment.
* A false ``If``, an empty ``For`` and a ``Macro`` body are passed over by a character scanner
  (``skip``/``skipTest`` in Gmsh.l) that can lose a quote and end inside a string.
  :func:`skip_end` replays that scanner, and the script is refused unless it ends where this
  tokenizer sees code.
"""

from .allow_list import ALLOWED_KEYWORDS, REFUSED_KEYWORD_REASON
from .checker import check
from .lexer import KEYWORDS, Token, tokenize
from .skipper import skip_end

__all__ = ["ALLOWED_KEYWORDS", "KEYWORDS", "REFUSED_KEYWORD_REASON", "Token", "check", "skip_end", "tokenize"]
