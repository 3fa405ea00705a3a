"""What the plugin discovery found, for ``lyapgrid plugins`` and ``lyapgrid --version`` (docs/plugins.md)."""
from __future__ import annotations


def plugin_status() -> dict:
    """Every plugin of both groups (loaded or broken, with its package), the law codes and the names usable
    as ``--controller`` / estimator.  Never raises for a broken plugin: that is what it reports."""
    import msgs_schema as ms
    from dse_node.factory import estimator_names, plugin_estimators
    from lyap_controller_node.registry import controller_names, plugin_laws
    codes = ms.law_codes()
    out = []
    for p in plugin_laws(include_broken=True) + plugin_estimators(include_broken=True):
        d = p.as_dict()
        if p.ok and p.group == "lyapgrid.controllers":
            d["law_code"] = codes.index(p.name)
        out.append(d)
    return {"plugins": out, "broken": [d for d in out if not d["ok"]], "controllers": list(controller_names()),
            "estimators": list(estimator_names()), "law_codes": list(codes)}


def version_text(version: str) -> str:
    """``lyapgrid --version``: the version line; when plugins are installed, the usable ones and one line per
    broken one."""
    try:
        st = plugin_status()
    except Exception as e:        # noqa: BLE001 - --version must print, whatever a plugin does
        return f"lyapgrid {version}\nplugins: discovery failed ({type(e).__name__}: {e})"
    if not st["plugins"]:
        return f"lyapgrid {version}"            # no plugin installed: the plain version line
    ok = [f"{d['name']} ({d['package']} {d['version']})" for d in st["plugins"] if d["ok"]]
    lines = [f"lyapgrid {version}", f"plugins: {', '.join(ok) if ok else 'none usable'}"]
    for d in st["broken"]:
        lines.append(f"broken plugin {d['name']} of package {d['package']} {d['version']} "
                     f"({d['group']}): {d['error']}")
    return "\n".join(lines)
