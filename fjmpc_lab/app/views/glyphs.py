"""Text the page can draw: symbols with a combining dot written out as derivatives.

Debian's Chromium has no font that composes a Greek letter with U+0307 (τ̇ came out as "ŧ"),
so every label, hint, plot title and lesson string goes through ``page_text`` on its way to
the page. The longer forms come first, so q̇_d reads "dq_d/dt", not "dq/dt_d".
"""

from __future__ import annotations

#: symbol -> what the page writes instead
PAGE_GLYPHS = {
    "q̇_d": "dq_d/dt",
    "q̈_d": "d²q_d/dt²",
    "τ̇_d": "dτ_d/dt",
    "τ̇": "dτ/dt",
    "θ̇": "dθ/dt",
    "q̇": "dq/dt",
    "q̈": "d²q/dt²",
    "δ̇": "dδ/dt",
    "φ̇": "dφ/dt",
}


def page_text(text: str) -> str:
    """``text`` with the glyphs Debian's Chromium cannot draw replaced (``PAGE_GLYPHS``)."""
    for symbol, words in PAGE_GLYPHS.items():
        text = text.replace(symbol, words)
    return text
