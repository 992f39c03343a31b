"""The HTML report of a calibration folder (:mod:`.html`) and the response-surface figures it embeds
(:mod:`.figures`)."""
