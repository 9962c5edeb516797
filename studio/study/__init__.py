"""User studies: the study file, counterbalancing, questionnaires and reports."""
