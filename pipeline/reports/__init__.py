"""What a person looks at: stage previews (:mod:`.preview`), the run report ``index.html``
(:mod:`.run`) and the figures it asks each stage for (:mod:`.figures`, drawn with the generic plots of
:mod:`.plots`), the sweep report (:mod:`.sweep`), and what the two pages share (:mod:`.html`: atomic
writes, escaping and number formatting, the inline CSS and script, deterministic figures)."""
