"""The report stage: tables against MA, the noise floor, figures, rendered as Markdown and HTML."""
