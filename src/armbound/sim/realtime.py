"""The sampled-data controller's former place: :mod:`armbound.control.sampled` holds
:class:`SampledController` and :class:`DifferenceVelocity` (they are controllers, model-free);
this module re-exports them for the code that imports them from here."""

from ..control.sampled import DifferenceVelocity, SampledController

__all__ = ["DifferenceVelocity", "SampledController"]
