"""Checks the deploy files against each other and against vcp itself (run by deploy/check.sh).

- YAML parses (every document), and the Kubernetes objects and compose services have the fields
  their kinds require;
- the image tag is the workspace version everywhere, with a pull policy that never looks for a
  locally built image in a registry;
- the UID Kubernetes runs as is the one the Dockerfile pins;
- the volume the coordinator's data is mounted on is a directory the image creates;
- every worker serves pieces to its peers (--listen; with --advertise, or on every interface,
  where the worker advertises its own address towards the coordinator);
- a systemd service writes only where ProtectSystem=strict lets it;
- Slurm's srun of the workers passes --cpus-per-task;
- with a `vcp` binary (argument 1), every flag of every vcp command line is one that command has.
"""

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import yaml

DEPLOY = Path(__file__).resolve().parent
ROOT = DEPLOY.parent
problems = []


def problem(where, what):
    problems.append(f"{where}: {what}")


def workspace_version():
    with open(ROOT / "Cargo.toml", "rb") as f:
        return tomllib.load(f)["workspace"]["package"]["version"]


def dockerfile_facts():
    text = (DEPLOY / "Dockerfile").read_text()
    uid = re.search(r"^ARG VCP_UID=(\d+)$", text, re.M)
    if not uid:
        problem("Dockerfile", "no `ARG VCP_UID=<number>`: the image's UID is not pinned")
    created = set()
    for line in re.findall(r"mkdir -p ([^&\n]+)", text):
        created.update(line.split())
    # Files the crates compile in (include_bytes!, include_str!) must be in the build stage.
    copied = {src.rstrip("/") for src in re.findall(r"^COPY (?!--from)(\S+)", text, re.M)}
    for source in sorted(ROOT.glob("*/src/**/*.rs")):
        for included in re.findall(r'include_(?:bytes|str)!\("([^"]+)"\)', source.read_text()):
            top = (source.parent / included).resolve().relative_to(ROOT).parts[0]
            if top not in copied and "." not in copied:
                problem("Dockerfile", f"{source.relative_to(ROOT)} compiles in {included}, "
                        f"but {top}/ is not copied into the build")
    return (int(uid.group(1)) if uid else None), created


def flags_of(argv):
    return [a.split("=", 1)[0] for a in argv if a.startswith("--")]


def check_compose(version, created, commands):
    where = "compose/compose.yaml"
    doc = yaml.safe_load((DEPLOY / "compose" / "compose.yaml").read_text())
    services = doc.get("services") or {}
    for name in ("coordinator", "worker"):
        if name not in services:
            problem(where, f"no `{name}` service")
    secrets = set(doc.get("secrets") or {})
    volumes = set(doc.get("volumes") or {})
    for name, service in services.items():
        if service.get("image") != f"vcp:{version}":
            problem(where, f"{name}: image {service.get('image')!r}, not vcp:{version}")
        if service.get("pull_policy") != "never":
            problem(where, f"{name}: pull_policy is not `never` (the image is built here)")
        for secret in service.get("secrets") or []:
            if secret not in secrets:
                problem(where, f"{name}: secret {secret!r} is not declared")
        for mount in service.get("volumes") or []:
            source, target = mount.split(":")[:2]
            if source in volumes and target not in created:
                problem(where, f"{name}: volume on {target}, which the image does not create "
                        "(it would come up owned by root)")
        command = service.get("command") or []
        if service.get("entrypoint") == ["/bin/sh", "-c"]:
            # `exec vcp ...` in a shell: compose's `$$` is a `$` for the shell.
            argv = command[0].replace("$$", "$").split()
            argv = argv[argv.index("vcp") + 1:]
        else:
            argv = command
        commands.append((f"{where} {name}", argv))
    build = (services.get("coordinator") or {}).get("build") or {}
    dockerfile = (DEPLOY / "compose" / build.get("context", ".") / build.get("dockerfile", ""))
    if not build or not dockerfile.resolve().is_file():
        problem(where, "coordinator: no `build` naming deploy/Dockerfile")


def containers(obj):
    spec = obj.get("spec", {}).get("template", {}).get("spec", {})
    return spec, spec.get("containers") or []


def check_kubernetes(version, uid, commands):
    where = "kubernetes/vcp.yaml"
    docs = [d for d in yaml.safe_load_all((DEPLOY / "kubernetes" / "vcp.yaml").read_text()) if d]
    kinds = {}
    for doc in docs:
        for key in ("apiVersion", "kind", "metadata"):
            if key not in doc:
                problem(where, f"an object without `{key}`")
        name = doc.get("metadata", {}).get("name", "?")
        kinds[(doc.get("kind"), name)] = doc
        if doc.get("kind") not in ("StatefulSet", "Deployment"):
            continue
        pod, cs = containers(doc)
        labels = doc["spec"]["template"]["metadata"].get("labels", {})
        for key, value in doc["spec"]["selector"]["matchLabels"].items():
            if labels.get(key) != value:
                problem(where, f"{name}: selector {key}={value} does not match the pod labels")
        context = pod.get("securityContext", {})
        if uid is not None and context.get("runAsUser") != uid:
            problem(where, f"{name}: runAsUser {context.get('runAsUser')}, the image's UID is {uid}")
        for c in cs:
            if c.get("image") != f"vcp:{version}":
                problem(where, f"{name}: image {c.get('image')!r}, not vcp:{version}")
            if c.get("imagePullPolicy") != "IfNotPresent":
                problem(where, f"{name}: imagePullPolicy is not IfNotPresent")
            env = {e["name"] for e in c.get("env") or []}
            for arg in c.get("args") or []:
                for var in re.findall(r"\$\((\w+)\)", arg):
                    if var not in env:
                        problem(where, f"{name}: args use $({var}), which env does not set")
            commands.append((f"{where} {name}", c.get("args") or []))
    service = kinds.get(("Service", "vcp-coordinator"))
    coordinator = kinds.get(("StatefulSet", "vcp-coordinator"))
    if service and coordinator:
        ports = {p.get("name") for c in containers(coordinator)[1] for p in c.get("ports", [])}
        for port in service["spec"]["ports"]:
            if port.get("targetPort") not in ports:
                problem(where, f"Service port {port.get('targetPort')!r} names no container port")


def systemd_unit(path):
    """The [Service] section's settings, each a list of values."""
    settings, section = {}, None
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        if section == "Service":
            settings.setdefault(key, []).append(value)
    return settings


def check_systemd(commands):
    for path in sorted((DEPLOY / "systemd").glob("*.service")):
        where = f"systemd/{path.name}"
        s = systemd_unit(path)
        env = dict(v.split("=", 1) for v in s.get("Environment", []))
        argv = s["ExecStart"][0].split()[1:]
        commands.append((where, argv))
        written = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a in ("--data-dir", "--cache-dir")]
        written += [env[k] for k in ("VCP_DATA_DIR", "VCP_CACHE_DIR") if k in env]
        if s.get("ProtectSystem") == ["strict"]:
            writable = [f"/var/lib/{d}" for d in s.get("StateDirectory", [])]
            writable += [f"/var/cache/{d}" for d in s.get("CacheDirectory", [])]
            writable += s.get("ReadWritePaths", [])
            for target in written:
                if not any(target == w or target.startswith(w + "/") for w in writable):
                    problem(where, f"writes {target}, read-only under ProtectSystem=strict")
        if argv[0] == "worker":
            has = set(flags_of(argv)) | {f"--{k[11:].lower()}" for k in env if k.startswith("VCP_WORKER_")}
            if "--listen" not in has:
                problem(where, "the worker serves no pieces (no --listen)")


def check_slurm():
    where = "slurm/vcp-cluster.sbatch"
    path = DEPLOY / "slurm" / "vcp-cluster.sbatch"
    syntax = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True)
    if syntax.returncode != 0:
        problem(where, f"bash -n: {syntax.stderr.strip()}")
    text = path.read_text().replace("\\\n", " ")
    workers = [l for l in text.splitlines() if l.startswith("srun") and "vcp worker" in l]
    if not workers:
        problem(where, "no srun line starts the workers")
    for line in workers:
        if "--cpus-per-task" not in line and "cpus[@]" not in line:
            problem(where, "srun of the workers does not pass --cpus-per-task")
        if "--listen" not in line:
            problem(where, "the workers serve no pieces (no --listen)")


def check_flags(vcp, commands):
    known = {}
    for where, argv in commands:
        if not argv:
            continue
        command = argv[0]
        if command not in known:
            out = subprocess.run([vcp, command, "--help"], capture_output=True, text=True)
            if out.returncode != 0:
                problem(where, f"`vcp {command}` is not a vcp command")
                known[command] = set()
                continue
            known[command] = set(re.findall(r"--[a-z][a-z0-9-]*", out.stdout))
        for flag in flags_of(argv[1:]):
            if flag not in known[command]:
                problem(where, f"`vcp {command}` has no flag {flag}")
        if command == "worker":
            flags = set(flags_of(argv))
            if "--listen" not in flags and not where.startswith("systemd"):
                problem(where, "the worker serves no pieces (no --listen)")
            if "--listen" in argv and "--advertise" not in flags and not where.startswith("systemd"):
                listen = argv[argv.index("--listen") + 1]
                if not listen.startswith("0.0.0.0:"):
                    problem(where, f"--listen {listen} without --advertise: peers cannot reach it")


def main():
    version = workspace_version()
    uid, created = dockerfile_facts()
    commands = []
    check_compose(version, created, commands)
    check_kubernetes(version, uid, commands)
    check_systemd(commands)
    check_slurm()
    if len(sys.argv) > 1:
        check_flags(sys.argv[1], commands)
    for p in problems:
        print(f"deploy/{p}", file=sys.stderr)
    if problems:
        sys.exit(1)
    print(f"deploy files consistent: image vcp:{version}, UID {uid}, "
          f"{len(commands)} vcp command lines checked")


if __name__ == "__main__":
    main()
