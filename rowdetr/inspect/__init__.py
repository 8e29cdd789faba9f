"""Looking inside the model: encoder proposals, decoder layers, PolySampler and attention points.

Two viewers, one data model (`InspectFrame`, from `rowdetr.inspect.frames`):

- rerun (`rowdetr.inspect.recording`): a recording per image, or one frame per image on a `frame`
  timeline, for the labeling server's Inspect page and `rowdetr predict --rerun`;
- viser (`rowdetr.inspect.viser_view`): a live view with a GUI, `rowdetr inspect --viser`.

Nothing here is imported by `rowdetr` itself, and nothing imports the web stack: rerun and viser are
imported by the modules that need them, so `rowdetr eval` and the model stay light.
"""
