"""Place recognition, loop closing, relocalisation, map reuse and localisation mode."""
