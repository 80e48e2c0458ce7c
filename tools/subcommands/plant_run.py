"""shiftbench plant-run: placeholder replaced below."""


def add_subparser(sub):
    p = sub.add_parser("plant-run", help="open-loop 1-2 upshift of the plant model alone")
    p.set_defaults(func=lambda a: 0)
