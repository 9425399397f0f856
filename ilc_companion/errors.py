"""The one base class of the companion's own errors. Every one of them is a sentence for the user
(what went wrong and how to fix it), printed as one line by the commands; anything else that
escapes is a bug."""


class CompanionError(Exception):
    pass
