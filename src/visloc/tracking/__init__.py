"""Localization of streams: a belief over the map's images carried from frame to frame
(``belief.py``: the filter's stages on arrays; ``tracker.py``: the tracker on a map session)."""
