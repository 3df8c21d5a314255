"""Phone sources for ``facts align``: the batch runner (:mod:`.align_job`), Praat TextGrids
(:mod:`.textgrid_source`) and pocketsphinx forced alignment (:mod:`.pocketsphinx_aligner`)."""
