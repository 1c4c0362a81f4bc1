"""Checks examples/k8s/ without a cluster (run by check.sh, after the schema
check): the Jobs agree with each other, and their containers' commands, run
here as written, produce a merged table equal to the unsharded sweep.

    python check.py QUADAPT_BINARY

What it cannot check: anything a cluster does (scheduling, the image, the
volume shared between pods, Kubernetes setting JOB_COMPLETION_INDEX).
"""

import hashlib
import math
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent


def load(name):
    docs = [d for d in yaml.safe_load_all((HERE / name).read_text()) if d]
    if len(docs) != 1:
        sys.exit(f"{name}: expected one object, found {len(docs)}")
    return docs[0]


def only_container(job, name):
    containers = job["spec"]["template"]["spec"]["containers"]
    if len(containers) != 1:
        sys.exit(f"{name}: expected one container")
    return containers[0]


def claim_and_mount(job, container, name):
    volumes = {v["name"]: v for v in job["spec"]["template"]["spec"]["volumes"]}
    (mount,) = container["volumeMounts"]
    claim = volumes[mount["name"]]["persistentVolumeClaim"]["claimName"]
    return claim, mount["mountPath"]


def cpus_of(request):
    """requests.cpu as the downward API gives it with divisor 1 (rounded up)."""
    text = str(request)
    return math.ceil(int(text[:-1]) / 1000) if text.endswith("m") else math.ceil(float(text))


def sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def run(argv, env, what):
    print(f"  $ {' '.join(argv)}" + (f"   [{what}]" if what else ""), flush=True)
    done = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"{what or argv[0]}: exit {done.returncode}\n{done.stderr}")


def main():
    binary = Path(sys.argv[1]).resolve()
    pvc, sweep, merge = load("results-pvc.yaml"), load("sweep-job.yaml"), load("merge-job.yaml")
    sw, mg = only_container(sweep, "sweep-job.yaml"), only_container(merge, "merge-job.yaml")
    spec = sweep["spec"]
    problems = []
    if spec.get("completionMode") != "Indexed":
        problems.append("sweep-job.yaml: completionMode must be Indexed (JOB_COMPLETION_INDEX)")
    n = spec["completions"]
    script = " ".join(sw["command"][2:] + sw.get("args", [])) if sw["command"][:2] == ["sh", "-c"] else ""
    shard = re.search(r'--shard "\$\{JOB_COMPLETION_INDEX\}/(\d+)"', script)
    if not shard or int(shard.group(1)) != n:
        problems.append(f"sweep-job.yaml: --shard must be \"${{JOB_COMPLETION_INDEX}}/{n}\" (completions {n})")
    campaign = re.search(r"quadapt sweep (\S+)", script)
    if not campaign or not (REPO / campaign.group(1)).is_file():
        problems.append("sweep-job.yaml: the campaign file is not in the repository")
    claims = {claim_and_mount(sweep, sw, "sweep")[0], claim_and_mount(merge, mg, "merge")[0], pvc["metadata"]["name"]}
    if len(claims) != 1:
        problems.append(f"one volume claim for the PVC, the sweep and the merge: found {sorted(claims)}")
    if "ReadWriteMany" not in pvc["spec"]["accessModes"]:
        problems.append("results-pvc.yaml: pods on different nodes need ReadWriteMany")
    sweep_mount = claim_and_mount(sweep, sw, "sweep")[1]
    merge_mount = claim_and_mount(merge, mg, "merge")[1]
    merge_argv = mg["command"] + mg.get("args", [])
    parts = [a for a in merge_argv if a.startswith(merge_mount + "/part-")]
    want = [f"{merge_mount}/part-{k}.csv" for k in range(n)]
    if parts != want:
        problems.append(f"merge-job.yaml: the parts must be {want}, are {parts}")
    if problems:
        sys.exit("\n".join(problems))
    print(f"consistent: {n} indexed completions, --shard I/{n}, merge of part-0..{n - 1}, claim {claims.pop()}")

    threads = cpus_of(sw["resources"]["requests"]["cpu"])
    with tempfile.TemporaryDirectory(prefix="quadapt-k8s-") as tmp:
        results = Path(tmp) / "results"
        results.mkdir()
        bindir = Path(tmp) / "bin"
        bindir.mkdir()
        (bindir / "quadapt").symlink_to(binary)
        base = dict(os.environ, PATH=f"{bindir}:{os.environ['PATH']}")

        def local(argv, mount):
            """The pod's command as written; only the mount point becomes
            this machine's directory (the working directory, /work in the
            image, is the repository)."""
            return [a.replace(mount, str(results)) for a in argv]

        print(f"the sweep's command, once per index ({sweep_mount} -> {results}):")
        for k in range(n):
            env = dict(base, JOB_COMPLETION_INDEX=str(k), QUADAPT_THREADS=str(threads))
            run(local(sw["command"] + sw.get("args", []), sweep_mount), env, f"JOB_COMPLETION_INDEX={k}")
        print("the merge's command:")
        run(local(merge_argv, merge_mount), base, "")
        whole = Path(tmp) / "unsharded.csv"
        print("the unsharded sweep:")
        run(["quadapt", "sweep", campaign.group(1), "--out", str(whole)], base, "")
        merged = results / "campaign.csv"
        a, b = sha256(merged), sha256(whole)
        print(f"sha256 merged    {a}\nsha256 unsharded {b}")
        if merged.read_bytes() != whole.read_bytes():
            sys.exit("the merged table differs from the unsharded one")
    print(f"OK: the Jobs' commands give the unsharded table ({n} shards)")


if __name__ == "__main__":
    main()
