"""Test settings shared by every test module."""

import os

from hypothesis import settings

# Property tests run 60 examples each by default (fast enough for every commit);
# `pytest --hypothesis-profile=thorough` runs 800.
settings.register_profile("default", max_examples=60, deadline=None)
settings.register_profile("thorough", max_examples=800, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
