"""What a person looks at: stage previews (:mod:`.preview`), the run report ``index.html``
(:mod:`.run`) and the sweep report (:mod:`.sweep`)."""
