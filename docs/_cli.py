"""The parser the CLI reference is generated from: shiftbench's, with its help texts made safe for reST.

sphinx-argparse reads every help text as reStructuredText; ours (and python-can's bus options) are
plain text, where ``|x|`` is an absolute value and `x` a quoted example.
"""
import argparse

from shiftbench.tools.cli import reference_parser


def escape_bars(text, quotes=False):
    """``text`` with every ``|`` outside literals escaped; ``quotes``: single back-quoted examples made literals."""
    if not text:
        return text
    parts = text.split("``")
    for i in range(0, len(parts), 2):   # outside ``literals``
        parts[i] = parts[i].replace("|", r"\|")
        if quotes:
            parts[i] = parts[i].replace("`", "``")
    return "``".join(parts)


def plain_to_rst(text):
    """A help text (plain text, perhaps python-can's with `quoted` examples) as reST."""
    if text and text.count("`") % 2:   # python-can's --bus-kwargs example leaves its last quote open
        text += "`"
    return escape_bars(text, quotes=True)


def parser():
    """Every subcommand with its arguments, help texts as reST."""
    top = reference_parser()
    stack = [top]
    while stack:
        p = stack.pop()
        p.description, p.epilog = plain_to_rst(p.description), plain_to_rst(p.epilog)
        for action in p._actions:
            action.help = plain_to_rst(action.help) if isinstance(action.help, str) else action.help
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:
                    choice.help = plain_to_rst(choice.help)
                stack.extend(action.choices.values())
    return top
