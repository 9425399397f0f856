"""The companion's own errors. Every one is a sentence for the user (what went wrong and how to fix
it), printed as one line by the commands, which exit with its class's code; anything else that
escapes is a bug.

- CompanionError (exit 1): what was asked could not be done: a flight, the vehicle, the link, a
  law's step, a file that could not be written.
- BadInput (exit 2): what the user gave is wrong (a mission, an argument, a key, a connection
  string, a law's option): fix it and run again; nothing was flown because of it.
"""


class CompanionError(Exception):
    exit_code = 1


class BadInput(CompanionError):
    exit_code = 2
