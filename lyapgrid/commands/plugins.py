"""lyapgrid plugins: the laws and estimators other packages registered (entry points), and the broken ones."""
from __future__ import annotations

NAME = "plugins"
HELP = ("list the plugin laws (entry-point group lyapgrid.controllers) and estimators (lyapgrid.estimators) "
        "that are installed, with their package, and any that failed to load and why")


def add_arguments(p):
    pass


def run(args):
    from lyapgrid.plugin_status import plugin_status
    st = plugin_status()
    if not args.json:
        for d in st["plugins"]:
            kind = "law" if d["group"] == "lyapgrid.controllers" else "estimator"
            state = "ok" if d["ok"] else f"BROKEN: {d['error']}"
            code = f", law code {d['law_code']}" if d.get("law_code") is not None else ""
            print(f"{kind:<9s} {d['name']:<12s} {d['package']} {d['version']} ({d['entry_point']}{code})  {state}")
        if not st["plugins"]:
            print("no plugins installed (entry-point groups lyapgrid.controllers, lyapgrid.estimators; "
                  "see docs/plugins.md)")
        print(f"controllers: {', '.join(st['controllers'])}")
        print(f"estimators:  {', '.join(st['estimators'])}")
    return st
