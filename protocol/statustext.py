"""STATUSTEXT longer than one message: MAVLink 2's chunks (fields ``id`` and ``chunk_seq``).

A text of at most 50 bytes goes as one message with ``id`` 0. A longer one is cut into
50-byte chunks that share a non-zero ``id`` and count ``chunk_seq`` from 0; the last chunk
holds a NUL (is shorter than 50 bytes; an empty one follows a text that fills its last chunk
exactly), as the MAVLink common message set defines them and ArduPilot sends them
(GCS_MAVLINK::send_textv). QGroundControl and MAVSDK put the chunks back together;
:class:`StatusTextAssembler` does it here.
"""

from __future__ import annotations

__all__ = ["TEXT_BYTES", "StatusTextAssembler", "statustext_chunks"]

TEXT_BYTES = 50  # STATUSTEXT.text
_MAX_CHUNKS = 255  # chunk_seq is a uint8


def statustext_chunks(text: str, text_id: int) -> list[tuple[bytes, int, int]]:
    """``(text bytes, id, chunk_seq)`` for each STATUSTEXT that carries ``text``; ``text_id``
    (1-65535) names a long text's chunks, a short text goes alone with id 0."""
    raw = text.encode("utf-8", "replace")[: TEXT_BYTES * (_MAX_CHUNKS - 1)]
    if len(raw) <= TEXT_BYTES:
        return [(raw, 0, 0)]
    chunks = [raw[i : i + TEXT_BYTES] for i in range(0, len(raw), TEXT_BYTES)]
    if len(chunks[-1]) == TEXT_BYTES:
        chunks.append(b"")  # the last chunk must hold a NUL
    return [(chunk, text_id, seq) for seq, chunk in enumerate(chunks)]


class StatusTextAssembler:
    """Whole texts from received STATUSTEXTs: :meth:`add` returns the text once complete
    (at once for id 0), else None. Chunks of one id from one sender are joined in
    ``chunk_seq`` order; a text whose chunks were lost in part (its last one too) is given
    as far as it came as soon as the sender sends any other text, short or long (marked
    "..." where chunks are missing): a sender sends a text's chunks back to back. MAVSDK
    drops such a text; here it reaches the event log, late and marked."""

    def __init__(self) -> None:
        self._parts: dict[int, dict[int, str]] = {}

    def add(self, text: str | bytes, text_id: int = 0, chunk_seq: int = 0) -> list[str]:
        """Texts this STATUSTEXT completes (usually none or one)."""
        if isinstance(text, bytes):
            text = text.decode("utf-8", "replace")
        text = text.split("\x00", 1)[0]
        done = [self._joined(other) for other in list(self._parts) if other != text_id]
        if text_id == 0:
            return [*done, text]
        parts = self._parts.setdefault(text_id, {})
        parts[chunk_seq] = text
        if len(text.encode("utf-8")) < TEXT_BYTES:  # the last chunk
            done.append(self._joined(text_id))
        return done

    def _joined(self, text_id: int) -> str:
        parts = self._parts.pop(text_id)
        last = max(parts)
        cut_short = len(parts[last].encode("utf-8")) >= TEXT_BYTES  # its last chunk was lost
        return "".join(parts.get(seq, "...") for seq in range(last + 1)) + "..." * cut_short
