"""What a person looks at: stage previews (:mod:`.preview`), the run report ``index.html``
(:mod:`.run`), the sweep report (:mod:`.sweep`), the plots the run report draws for a stage
(:mod:`.plots`), and what the two pages share (:mod:`.html`: atomic writes, escaping and number
formatting, the inline CSS and script, deterministic figures)."""
