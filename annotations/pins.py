"""Turning the pins a save sends into the pins it stores: on the image, and in their authors' names."""

from __future__ import annotations

from annotations.schemas import Pin, PinInput


class PinError(ValueError):
    """A pin that cannot be stored; the message names it ("pins[2].x: ...")."""


def make_pins(pins: list[PinInput], before: list[Pin], saver: str, width: int, height: int) -> list[Pin]:
    """The pins to store: each inside the width x height image; a pin `before` had (the same point, text and
    author) keeps its author, every other one is the saver's, whatever author the client wrote."""
    kept = {(pin.x, pin.y, pin.text, pin.author) for pin in before}
    stored = []
    for i, pin in enumerate(pins):
        for axis, value, size in (("x", pin.x, width), ("y", pin.y, height)):
            if not 0 <= value <= size:
                raise PinError(f"pins[{i}].{axis}: {value:g} lies outside the {width}x{height} image "
                               f"(0 to {size})")
        author = pin.author if (pin.x, pin.y, pin.text, pin.author) in kept else saver
        stored.append(Pin(x=pin.x, y=pin.y, text=pin.text, author=author))
    return stored
