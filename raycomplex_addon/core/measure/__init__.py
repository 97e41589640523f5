"""Measuring an algorithm: the measure loop (:mod:`.loop`), the structure cache (:mod:`.cache`) and the statistics (:mod:`.stats`)."""
