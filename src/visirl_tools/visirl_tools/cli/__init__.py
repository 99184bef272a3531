"""Command-line verbs behind `./visirl` (topic, bag and the job verbs)."""
