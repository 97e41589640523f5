"""Measuring an algorithm: the measure loop (:mod:`.loop`) and its statistics (:mod:`.stats`)."""
