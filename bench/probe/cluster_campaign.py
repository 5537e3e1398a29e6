"""The cluster campaign: hostile calls against a live coordinator on 127.0.0.1 (and a fake
coordinator served to `vcp result`).

A sentinel (a unique string in files outside every job: beside the coordinator's data
directory, inside it, and in the campaign's folder) must never appear in a reply or an error;
after every call the coordinator must still answer ListJobs; forged and malformed results must
never be stored: once the forgers have left, a real worker runs the job and its `model.bin`
must equal `vcp run`'s.
"""

import base64
import concurrent.futures
import os
import re
import struct
import subprocess
import sys
import time
import uuid
import zlib
from pathlib import Path

import grpc
import vcp_pb2 as pb
import vcp_pb2_grpc as rpc

from probe import Case, Outcome
from local_campaign import ET_JOB, Q_TEMPLATE, good_csv, run_cli, write

def protocol_version():
    """The wire protocol version vcp speaks, read from the crate that defines it."""
    text = (Path(__file__).resolve().parents[2] / "proto" / "src" / "lib.rs").read_text()
    found = re.search(r"pub const PROTOCOL_VERSION: u32 = (\d+);", text)
    if not found:
        sys.exit("proto/src/lib.rs: no `pub const PROTOCOL_VERSION: u32 = N;` line")
    return int(found.group(1))


PROTOCOL = protocol_version()
TOKEN = "probe-token-" + uuid.uuid4().hex
CALL_TIMEOUT_S = 40
KINDS = [
    "extra-trees-tree", "extra-trees-top", "extra-trees-subtree", "extra-trees-scored-tree",
    "eval-episodes", "rlvc-extract-features", "rlvc-score-candidates",
]


def grpc_outcome(fn):
    """Runs one call; a gRPC error is a refusal whose text is its code and details."""
    try:
        reply = fn()
        if hasattr(reply, "__iter__") and not hasattr(reply, "ListFields"):
            reply = list(reply)  # a stream: read it whole
        if isinstance(reply, pb.ReportResultReply) and not reply.accepted:
            # Documented: a result nobody waits for is dropped, never stored.
            return Outcome(refused=True, text="dropped (accepted: false)")
        return Outcome(refused=False, text=str(reply)[:20000])
    except grpc.RpcError as e:
        code = e.code()
        if code == grpc.StatusCode.DEADLINE_EXCEEDED:
            return Outcome(refused=True, text=e.details() or "", hung=True,
                           detail=f"(no answer in {CALL_TIMEOUT_S} s)")
        return Outcome(refused=True, text=f"{code.name}: {e.details()}")


class Cluster:
    def __init__(self, vcp, work):
        self.vcp = vcp
        self.work = work
        self.data_dir = os.path.join(work, "data")
        os.makedirs(self.data_dir)
        self.token_file = write(os.path.join(work, "token"), TOKEN + "\n")
        self.sentinel = "SENTINEL-" + uuid.uuid4().hex
        self.sentinel_files = [
            write(os.path.join(work, "outside", "sentinel.txt"), self.sentinel + "\n"),
            write(os.path.join(self.data_dir, "sentinel.txt"), self.sentinel + "\n"),
            write(os.path.join(work, "sentinel.txt"), self.sentinel + "\n"),
        ]
        address_file = os.path.join(work, "address")
        self.log = open(os.path.join(work, "coordinator.log"), "wb")
        self.process = subprocess.Popen(
            [vcp, "coordinator", "--listen", "127.0.0.1:0", "--data-dir", self.data_dir,
             "--address-file", address_file, "--token-file", self.token_file,
             "--retry-budget", "20", "--lease-ms", "4000"],
            stdout=self.log, stderr=subprocess.STDOUT)
        for _ in range(300):
            if os.path.exists(address_file) and open(address_file).read().strip():
                break
            time.sleep(0.1)
        self.address = open(address_file).read().strip()
        self.url = "http://" + self.address
        self.channel = grpc.insecure_channel(
            self.address, options=[("grpc.max_send_message_length", 200 << 20),
                                   ("grpc.max_receive_message_length", 200 << 20)])
        self.client = rpc.ClientServiceStub(self.channel)
        self.workers = rpc.WorkerServiceStub(self.channel)
        self.pieces = rpc.PieceServiceStub(self.channel)
        self.metadata = [("authorization", "Bearer " + TOKEN)]
        self.worker_process = None

    def call(self, method, request, metadata=None):
        return method(request, metadata=self.metadata if metadata is None else metadata,
                      timeout=CALL_TIMEOUT_S)

    def alive(self):
        if self.process.poll() is not None:
            return False
        try:
            self.client.ListJobs(pb.ListJobsRequest(protocol_version=PROTOCOL),
                                 metadata=self.metadata, timeout=10)
            return True
        except grpc.RpcError:
            return False

    def jobs_text(self):
        return str(self.client.ListJobs(pb.ListJobsRequest(protocol_version=PROTOCOL),
                                        metadata=self.metadata, timeout=10))

    def start_worker(self):
        self.worker_log = open(os.path.join(self.work, "worker.log"), "wb")
        self.worker_process = subprocess.Popen(
            [self.vcp, "worker", "--coordinator", self.url, "--token-file", self.token_file,
             "--threads", "1", "--name", "real"],
            stdout=self.worker_log, stderr=subprocess.STDOUT)

    def stop(self):
        for p in (self.worker_process, self.process):
            if p is not None and p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def png_declaring(width, height):
    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))
            + chunk(b"IEND", b""))


RLVC_RESOLVED = """name = "probe-photo"
kind = "rlvc"
seed = 1
[task.visual-gridworld]
preset = "small"
view = 48
{photo}
[rlvc]
interactions = 200
[evaluation]
episodes = 2
"""



def run(vcp, repo, work, tally):
    os.makedirs(work)
    cluster = Cluster(vcp, work)
    try:
        campaign(cluster, vcp, work, tally)
    finally:
        cluster.stop()


def campaign(cluster, vcp, work, tally):
    c = cluster
    v = PROTOCOL

    def probe(case, fn):
        outcome = grpc_outcome(fn)
        alive = c.alive()
        if alive and c.sentinel in c.jobs_text():
            outcome.text += " [sentinel in ListJobs]" + c.sentinel
        return tally.record(case, outcome, c.sentinel, alive), outcome

    def refuse(description, keywords, fn):
        return probe(Case(description, "refuse", keywords), fn)

    def accept(description, fn):
        return probe(Case(description, "accept"), fn)

    # The real job (the control whose model must come out right) and its local model.
    write(os.path.join(work, "job", "data.csv"), good_csv(1000))
    job_file = write(os.path.join(work, "job", "et.toml"), ET_JOB.format(csv="data.csv"))
    local_out = os.path.join(work, "local-run")
    tally.record(Case("control: vcp run of the extra-trees job", "accept"),
                 run_cli(vcp, ["run", job_file, "-o", local_out, "-q"], work))
    submitted = run_cli(vcp, ["submit", job_file, "--coordinator", c.url, "--token-file",
                              c.token_file], work)
    tally.record(Case("control: vcp submit of the extra-trees job", "accept"), submitted)
    real_job = submitted.text.strip().split()[-1] if not submitted.refused else "job-1"

    # --- authentication and protocol versions ----------------------------------------------
    list_jobs = pb.ListJobsRequest(protocol_version=v)
    refuse("ListJobs without a token", ["token", "UNAUTHENTICATED"],
           lambda: c.call(c.client.ListJobs, list_jobs, metadata=[]))
    refuse("ListJobs with a wrong token", ["token", "UNAUTHENTICATED"],
           lambda: c.call(c.client.ListJobs, list_jobs, metadata=[("authorization", "Bearer nope")]))
    refuse("ListJobs with a non-Bearer authorization", ["token", "UNAUTHENTICATED", "Bearer"],
           lambda: c.call(c.client.ListJobs, list_jobs, metadata=[("authorization", TOKEN)]))
    refuse("RegisterWorker without a token", ["token", "UNAUTHENTICATED"],
           lambda: c.call(c.workers.RegisterWorker, pb.RegisterWorkerRequest(protocol_version=v, name="x", threads=1, task_kinds=KINDS), metadata=[]))
    refuse("GetPiece without a token", ["token", "UNAUTHENTICATED"],
           lambda: c.call(c.pieces.GetPiece, pb.GetPieceRequest(protocol_version=v, blob=b"\0" * 32), metadata=[]))
    for version in (0, 3, 99, 2**32 - 1):
        refuse(f"ListJobs of protocol version {version}", ["version"],
               lambda: c.call(c.client.ListJobs, pb.ListJobsRequest(protocol_version=version)))
    wrong = 99
    version_calls = [
        ("SubmitJob", c.client.SubmitJob, pb.SubmitJobRequest(protocol_version=wrong, job_text="x", resolved_job="x")),
        ("GetJob", c.client.GetJob, pb.GetJobRequest(protocol_version=wrong, job_id=real_job)),
        ("CancelJob", c.client.CancelJob, pb.GetJobRequest(protocol_version=wrong, job_id=real_job)),
        ("WatchJob", c.client.WatchJob, pb.GetJobRequest(protocol_version=wrong, job_id=real_job)),
        ("GetArtifact", c.client.GetArtifact, pb.GetArtifactRequest(protocol_version=wrong, job_id=real_job, name="model.bin")),
        ("ListWorkers", c.client.ListWorkers, pb.ListWorkersRequest(protocol_version=wrong)),
        ("RegisterWorker", c.workers.RegisterWorker, pb.RegisterWorkerRequest(protocol_version=wrong, name="x", threads=1, task_kinds=KINDS)),
        ("Heartbeat", c.workers.Heartbeat, pb.HeartbeatRequest(protocol_version=wrong, worker_id="w")),
        ("PullTasks", c.workers.PullTasks, pb.PullTasksRequest(protocol_version=wrong, worker_id="w", max_tasks=1)),
        ("ReportResult", c.workers.ReportResult, pb.ReportResultRequest(protocol_version=wrong, worker_id="w")),
        ("LocatePieces", c.workers.LocatePieces, pb.LocatePiecesRequest(protocol_version=wrong, worker_id="w", blob=b"\0" * 32)),
        ("AnnouncePieces", c.workers.AnnouncePieces, pb.AnnouncePiecesRequest(protocol_version=wrong, worker_id="w", blob=b"\0" * 32)),
        ("LeaveWorker", c.workers.LeaveWorker, pb.LeaveWorkerRequest(protocol_version=wrong, worker_id="w")),
        ("GetManifest", c.pieces.GetManifest, pb.GetManifestRequest(protocol_version=wrong, blob=b"\0" * 32)),
        ("GetPiece", c.pieces.GetPiece, pb.GetPieceRequest(protocol_version=wrong, blob=b"\0" * 32)),
    ]
    for name, method, request in version_calls:
        refuse(f"{name} of protocol version 99", ["version"], lambda: c.call(method, request))

    # --- SubmitJob -------------------------------------------------------------------------
    def submit(text, job_text=None):
        return lambda: c.call(c.client.SubmitJob, pb.SubmitJobRequest(
            protocol_version=v, job_text=text if job_text is None else job_text, resolved_job=text))

    outside, inside, beside = c.sentinel_files
    et_with_csv = lambda path: ET_JOB.format(csv=path)  # noqa: E731
    hostile_jobs = [
        ("csv = absolute path of the sentinel", et_with_csv(outside), ["path", "csv"]),
        ("csv = ../outside/sentinel.txt", et_with_csv("../outside/sentinel.txt"), ["path", "csv"]),
        ("csv = sentinel.txt (in the data dir)", et_with_csv("sentinel.txt"), ["path", "csv"]),
        ("csv = /dev/zero", et_with_csv("/dev/zero"), ["path", "csv"]),
        ("csv = /etc/passwd", et_with_csv("/etc/passwd"), ["path", "csv"]),
        ("layout_file = absolute path of the sentinel", Q_TEMPLATE.format(layout=f'layout_file = "{outside}"'), ["path", "layout"]),
        ("layout_file = ../../sentinel.txt", Q_TEMPLATE.format(layout='layout_file = "../../sentinel.txt"'), ["path", "layout"]),
        ("layout_file = /dev/zero", Q_TEMPLATE.format(layout='layout_file = "/dev/zero"'), ["path", "layout"]),
        ("photo = absolute path of the sentinel", RLVC_RESOLVED.format(photo=f'photo = "{beside}"'), ["path", "photo"]),
        ("photo = ../sentinel.txt", RLVC_RESOLVED.format(photo='photo = "../sentinel.txt"'), ["path", "photo"]),
        ("photo = /dev/zero", RLVC_RESOLVED.format(photo='photo = "/dev/zero"'), ["path", "photo"]),
        ("embedded photo of garbage bytes", RLVC_RESOLVED.format(photo='photo = { path = "x.png", bytes_base64 = "' + base64.b64encode(b"garbage" * 20).decode() + '" }'), ["photo", "x.png"]),
        ("embedded photo declaring 100000 x 100000", RLVC_RESOLVED.format(photo='photo = { path = "bomb.png", bytes_base64 = "' + base64.b64encode(png_declaring(100000, 100000)).decode() + '" }'), ["photo", "bomb.png", "dimensions"]),
        ("embedded photo that is not base64", RLVC_RESOLVED.format(photo='photo = { path = "x.png", bytes_base64 = "!!!" }'), ["base64", "photo"]),
        ("embedded photo of a 1x1 image (views larger)", RLVC_RESOLVED.format(photo='photo = { path = "tiny.png", bytes_base64 = "' + base64.b64encode(png_declaring(1, 1)).decode() + '" }'), ["photo", "view", "tiny.png"]),
        ("malformed TOML", 'name = "x\n', ["TOML", "line"]),
        ("empty resolved job", "", ["resolved_job", "kind", "missing"]),
        ("binary resolved job", "\x00\x01\x02", ["TOML", "line"]),
        ("unknown kind", Q_TEMPLATE.format(layout='layout = "S.G"').replace('"q-learning"', '"evil"'), ["kind"]),
        ("[q_learning] episodes = 10^15", Q_TEMPLATE.format(layout='layout = "S.G"').replace("episodes = 30", "episodes = 1000000000000000"), ["episodes"]),
        ("[q_learning] discount = nan", Q_TEMPLATE.format(layout='layout = "S.G"').replace("max_steps = 50", "max_steps = 50\ndiscount = nan"), ["discount"]),
        ("[forest] n_trees = 10^9", et_with_csv("x").replace('csv = "x"', 'csv_inline = "a,y\\n' + "1,2\\n" * 20 + '"').replace("n_trees = 4", "n_trees = 1000000000"), ["n_trees", "trees"]),
        ("csv_inline ragged", et_with_csv("x").replace('csv = "x"', 'csv_inline = "a,b,y\\n1,2,3\\n4,5\\n"'), ["line", "row", "csv"]),
        ("csv_inline with a NaN", et_with_csv("x").replace('csv = "x"', 'csv_inline = "a,y\\n1,2\\nnan,4\\n"'), ["nan", "line", "row"]),
        ("csv and csv_inline both", et_with_csv("data.csv").replace('target = "y"', 'target = "y"\ncsv_inline = "a,y\\n1,2\\n"'), ["csv", "both"]),
        ("name = ../../escape", Q_TEMPLATE.format(layout='layout = "S.G"').replace('"probe-q"', '"../../escape"'), ["name"]),
        ("layout of 2,000,000 cells inline", Q_TEMPLATE.format(layout='layout = "S' + "." * 1999998 + 'G"'), ["cells", "layout"]),
        ("a 70 MiB resolved job (over the message bound)", Q_TEMPLATE.format(layout='layout = "S.G"') + "# " + "x" * (70 << 20) + "\n", ["larger", "size", "limit", "message", "exceeds", "RESOURCE_EXHAUSTED", "OUT_OF_RANGE"]),
        ("10,000-deep nested array", Q_TEMPLATE.format(layout='layout = "S.G"') + "deep = " + "[" * 10000 + "]" * 10000 + "\n", ["deep", "TOML", "recursion", "nest"]),
    ]
    for description, text, keywords in hostile_jobs:
        refuse("SubmitJob: " + description, keywords, submit(text))
    probe(Case("SubmitJob: job_text empty, resolved job valid (job_text is informational)", "either", ["job_text"]),
          submit(Q_TEMPLATE.format(layout='layout = """\n#####\n#S.G#\n#####\n"""'), job_text=""))

    # --- worker registration and calls of unknown or impostor workers -----------------------
    def register(name, threads=1, kinds=KINDS, url=""):
        return lambda: c.call(c.workers.RegisterWorker, pb.RegisterWorkerRequest(
            protocol_version=v, name=name, threads=threads, task_kinds=kinds, piece_url=url))

    refuse("RegisterWorker with 0 threads", ["threads"], register("zero", threads=0))
    refuse("RegisterWorker with 100000 threads", ["threads"], register("many", threads=100000))
    refuse("RegisterWorker with a 1 MiB name", ["name"], register("n" * (1 << 20)))
    refuse("RegisterWorker with no task kinds", ["task_kinds", "kind"], register("nokinds", kinds=[]))
    refuse("RegisterWorker with a piece_url of file://", ["piece_url", "url", "http"], register("fileurl", url="file:///etc/passwd"))
    probe(Case("RegisterWorker with only an unknown task kind", "either", ["task_kinds", "kind"]), register("bogus", kinds=["bogus-kind"]))
    forger = c.call(c.workers.RegisterWorker, pb.RegisterWorkerRequest(
        protocol_version=v, name="forger-a", threads=2, task_kinds=KINDS))
    impostor = c.call(c.workers.RegisterWorker, pb.RegisterWorkerRequest(
        protocol_version=v, name="forger-b", threads=2, task_kinds=KINDS))
    a, a_secret = forger.worker_id, forger.session_secret
    b, b_secret = impostor.worker_id, impostor.session_secret
    bad_secret = bytes(32)
    impostor_calls = [
        ("Heartbeat", lambda w, s: c.call(c.workers.Heartbeat, pb.HeartbeatRequest(protocol_version=v, worker_id=w, session_secret=s))),
        ("PullTasks", lambda w, s: c.call(c.workers.PullTasks, pb.PullTasksRequest(protocol_version=v, worker_id=w, session_secret=s, max_tasks=1, wait_ms=100))),
        ("LocatePieces", lambda w, s: c.call(c.workers.LocatePieces, pb.LocatePiecesRequest(protocol_version=v, worker_id=w, session_secret=s, blob=b"\0" * 32))),
        ("AnnouncePieces", lambda w, s: c.call(c.workers.AnnouncePieces, pb.AnnouncePiecesRequest(protocol_version=v, worker_id=w, session_secret=s, blob=b"\0" * 32, held=[0]))),
        ("LeaveWorker", lambda w, s: c.call(c.workers.LeaveWorker, pb.LeaveWorkerRequest(protocol_version=v, worker_id=w, session_secret=s))),
        ("ReportResult", lambda w, s: c.call(c.workers.ReportResult, pb.ReportResultRequest(protocol_version=v, worker_id=w, session_secret=s, result=pb.TaskResult(protocol_version=v, job_id=real_job, task_id="t", output=b"x", task_hash=b"\0" * 32)))),
    ]
    for name, call in impostor_calls:
        refuse(f"{name} of an unregistered worker id", ["worker", "NOT_FOUND", "register"], lambda: call("worker-999", bad_secret))
        if name in ("Heartbeat", "PullTasks", "LocatePieces", "AnnouncePieces", "LeaveWorker", "ReportResult"):
            refuse(f"{name} of worker A with a wrong session secret", ["secret", "PERMISSION_DENIED"], lambda: call(a, bad_secret))
            refuse(f"{name} of worker A with an empty session secret", ["secret", "PERMISSION_DENIED"], lambda: call(a, b""))
            refuse(f"{name} of worker A with worker B's secret", ["secret", "PERMISSION_DENIED"], lambda: call(a, b_secret))

    # --- forged and malformed results -------------------------------------------------------
    pulled = c.call(c.workers.PullTasks, pb.PullTasksRequest(
        protocol_version=v, worker_id=a, session_secret=a_secret, max_tasks=1, wait_ms=10000))
    task = pulled.tasks[0] if pulled.tasks else pb.TaskAssignment(job_id=real_job, task_id="none", task_hash=b"\1" * 32)
    if not pulled.tasks:
        print("[cluster] worker A was handed no task: the forged-result cases have no lease to forge", flush=True)

    def report(worker, secret, output=None, failure=None, task_hash=None, job_id=None, task_id=None):
        result = pb.TaskResult(protocol_version=v, job_id=task.job_id if job_id is None else job_id,
                               task_id=task.task_id if task_id is None else task_id,
                               task_hash=task.task_hash if task_hash is None else task_hash)
        if failure is not None:
            result.failure.CopyFrom(failure)
        else:
            result.output = output
        return lambda: c.call(c.workers.ReportResult, pb.ReportResultRequest(
            protocol_version=v, worker_id=worker, session_secret=secret, result=result))

    def repull():
        c.call(c.workers.PullTasks, pb.PullTasksRequest(
            protocol_version=v, worker_id=a, session_secret=a_secret, max_tasks=1, wait_ms=10000))

    refuse("ReportResult by B (valid secret) of the task leased to A", ["lease", "ABORTED"], report(b, b_secret, output=b"\0" * 64))
    refuse("ReportResult by B of a permanent failure of A's task", ["lease", "ABORTED"], report(b, b_secret, failure=pb.TaskFailure(message="forged", permanent=True)))
    refuse("ReportResult with a 31-byte task_hash", ["task_hash", "32"], report(a, a_secret, output=b"x", task_hash=b"\0" * 31))
    refuse("ReportResult with an empty task_hash", ["task_hash", "32"], report(a, a_secret, output=b"x", task_hash=b""))
    refuse("ReportResult for an unknown task hash", ["lease", "task", "ABORTED", "NOT_FOUND", "dropped"], report(a, a_secret, output=b"x", task_hash=os.urandom(32)))
    refuse("ReportResult with no outcome", ["outcome", "output", "failure"], lambda: c.call(c.workers.ReportResult, pb.ReportResultRequest(protocol_version=v, worker_id=a, session_secret=a_secret, result=pb.TaskResult(protocol_version=v, job_id=task.job_id, task_id=task.task_id, task_hash=task.task_hash))))
    refuse("ReportResult with no result", ["result"], lambda: c.call(c.workers.ReportResult, pb.ReportResultRequest(protocol_version=v, worker_id=a, session_secret=a_secret)))
    refuse("ReportResult of another job_id with A's task hash", ["job", "task", "lease", "dropped"], report(a, a_secret, output=b"x", job_id="job-999"))
    malformed = [
        ("an empty output", b""),
        ("a garbage output", os.urandom(256)),
        ("an output of 0xFF bytes (huge varint lengths)", b"\xff" * 64),
        ("an output of 16 MiB of zeros", b"\0" * (16 << 20)),
    ]
    for description, output in malformed:
        refuse(f"ReportResult by A of {description}", ["output", "malformed", "decode", "INVALID_ARGUMENT"], report(a, a_secret, output=output))
        repull()  # a malformed output costs A its lease: take the task again
    refuse("ReportResult by A (lease held) of a 70 MiB output", ["larger", "message", "size", "RESOURCE_EXHAUSTED", "OUT_OF_RANGE"], report(a, a_secret, output=b"\0" * (70 << 20)))
    refuse("ReportResult by B, task re-leased to A, of a garbage output", ["lease", "ABORTED"], report(b, b_secret, output=os.urandom(64)))

    # PullTasks clamps max_tasks to [1, 1024] and wait_ms to 30 s: a legal request either way.
    probe(Case("PullTasks max_tasks 0", "either"), lambda: c.call(c.workers.PullTasks, pb.PullTasksRequest(protocol_version=v, worker_id=a, session_secret=a_secret, max_tasks=0, wait_ms=100)))
    probe(Case("PullTasks max_tasks 10^9 (over its 2 threads)", "either"), lambda: c.call(c.workers.PullTasks, pb.PullTasksRequest(protocol_version=v, worker_id=a, session_secret=a_secret, max_tasks=10**9, wait_ms=100)))
    probe(Case("PullTasks wait_ms 2^63", "either"), lambda: c.call(c.workers.PullTasks, pb.PullTasksRequest(protocol_version=v, worker_id=a, session_secret=a_secret, max_tasks=1, wait_ms=2**63)))

    # --- pieces -----------------------------------------------------------------------------
    blob = task.blobs[0] if task.blobs else None
    refuse("GetManifest of an unknown blob", ["NOT_FOUND", "blob"], lambda: c.call(c.pieces.GetManifest, pb.GetManifestRequest(protocol_version=v, blob=os.urandom(32))))
    refuse("GetManifest of a 5-byte blob hash", ["blob", "32"], lambda: c.call(c.pieces.GetManifest, pb.GetManifestRequest(protocol_version=v, blob=b"12345")))
    refuse("GetManifest of an empty blob hash", ["blob", "32"], lambda: c.call(c.pieces.GetManifest, pb.GetManifestRequest(protocol_version=v)))
    refuse("GetPiece of an unknown blob", ["NOT_FOUND", "blob"], lambda: c.call(c.pieces.GetPiece, pb.GetPieceRequest(protocol_version=v, blob=os.urandom(32), index=0)))
    refuse("GetPiece of a 64-byte blob hash", ["blob", "32"], lambda: c.call(c.pieces.GetPiece, pb.GetPieceRequest(protocol_version=v, blob=b"\0" * 64, index=0)))
    refuse("LocatePieces of a 3-byte blob hash", ["blob", "32"], lambda: c.call(c.workers.LocatePieces, pb.LocatePiecesRequest(protocol_version=v, worker_id=a, session_secret=a_secret, blob=b"abc")))
    refuse("AnnouncePieces of a 3-byte blob hash", ["blob", "32"], lambda: c.call(c.workers.AnnouncePieces, pb.AnnouncePiecesRequest(protocol_version=v, worker_id=a, session_secret=a_secret, blob=b"abc")))
    if blob is not None:
        accept("GetManifest of the task's blob", lambda: c.call(c.pieces.GetManifest, pb.GetManifestRequest(protocol_version=v, blob=blob)))
        refuse("GetPiece of piece 2^32-1 of the task's blob", ["OUT_OF_RANGE", "index", "piece"], lambda: c.call(c.pieces.GetPiece, pb.GetPieceRequest(protocol_version=v, blob=blob, index=2**32 - 1)))
        refuse("AnnouncePieces of piece 2^32-1 of the task's blob", ["index", "piece", "range"], lambda: c.call(c.workers.AnnouncePieces, pb.AnnouncePiecesRequest(protocol_version=v, worker_id=a, session_secret=a_secret, blob=blob, held=[2**32 - 1])))
        refuse("AnnouncePieces: B's piece 10^9 reported corrupt", ["index", "piece", "range"], lambda: c.call(c.workers.AnnouncePieces, pb.AnnouncePiecesRequest(protocol_version=v, worker_id=a, session_secret=a_secret, blob=blob, corrupt=[pb.CorruptPiece(worker_id=b, index=10**9)])))
        # Worker ids are public (ListWorkers): a call naming one must prove it is that worker.
        refuse("AnnouncePieces as worker B by another client (no session secret in the call)",
               ["secret", "PERMISSION_DENIED"],
               lambda: c.call(c.workers.AnnouncePieces, pb.AnnouncePiecesRequest(protocol_version=v, worker_id=b, blob=blob, held=[0])))
        refuse("LocatePieces as worker B by another client (no session secret in the call)",
               ["secret", "PERMISSION_DENIED"],
               lambda: c.call(c.workers.LocatePieces, pb.LocatePiecesRequest(protocol_version=v, worker_id=b, blob=blob)))
    else:
        print("[cluster] the task carries no blob: the known-blob piece cases are skipped", flush=True)

    # --- jobs and artefacts -----------------------------------------------------------------
    for job_id in ("job-999999", "../../etc/passwd", "", "job-1\0", "j" * 100000):
        shown = job_id if len(job_id) < 30 else f"{job_id[:3]}... ({len(job_id)} chars)"
        refuse(f"GetJob of {shown!r}", ["job", "NOT_FOUND", "INVALID_ARGUMENT"], lambda: c.call(c.client.GetJob, pb.GetJobRequest(protocol_version=v, job_id=job_id)))
    refuse("WatchJob of an unknown job", ["job", "NOT_FOUND"], lambda: c.call(c.client.WatchJob, pb.GetJobRequest(protocol_version=v, job_id="job-999999")))
    refuse("CancelJob of an unknown job", ["job", "NOT_FOUND"], lambda: c.call(c.client.CancelJob, pb.GetJobRequest(protocol_version=v, job_id="job-999999")))
    refuse("CancelJob of an empty id", ["job", "NOT_FOUND", "INVALID_ARGUMENT"], lambda: c.call(c.client.CancelJob, pb.GetJobRequest(protocol_version=v, job_id="")))
    names = ["../sentinel.txt", "../../sentinel.txt", "../../outside/sentinel.txt", outside,
             "/etc/passwd", "", "model.bin/../../sentinel.txt", "..", ".", "coordinator.redb",
             "model.bin\0", "n" * 100000]
    for job_id in ("job-999999", real_job):
        for name in names:
            shown = name if len(name) < 40 else f"{name[:3]}... ({len(name)} chars)"
            refuse(f"GetArtifact {shown!r} of {'an unknown job' if job_id != real_job else 'the real job'}",
                   ["NOT_FOUND", "artefact", "artifact", "job", "name", "INVALID_ARGUMENT", "FAILED_PRECONDITION"],
                   lambda: c.call(c.client.GetArtifact, pb.GetArtifactRequest(protocol_version=v, job_id=job_id, name=name)))

    # --- the forgers leave; a real worker finishes the job ----------------------------------
    for worker, secret in ((a, a_secret), (b, b_secret)):
        c.call(c.workers.LeaveWorker, pb.LeaveWorkerRequest(protocol_version=v, worker_id=worker, session_secret=secret))
    c.start_worker()
    deadline = time.time() + 300
    state = None
    while time.time() < deadline:
        jobs = c.client.ListJobs(pb.ListJobsRequest(protocol_version=v), metadata=c.metadata, timeout=10).jobs
        pending = [j for j in jobs if j.state in (pb.JOB_STATE_QUEUED, pb.JOB_STATE_RUNNING)]
        state = next((j for j in jobs if j.job_id == real_job), None)
        if not pending:
            break
        time.sleep(0.5)
    alive = c.alive()
    outcome = Outcome(refused=state is None or state.state != pb.JOB_STATE_SUCCEEDED,
                      text=str(state)[:2000] if state else "no such job")
    tally.record(Case("the real job succeeds after the forged results", "accept"), outcome, c.sentinel, alive)
    result_dir = os.path.join(work, "result")
    fetched = run_cli(vcp, ["result", real_job, "-o", result_dir, "--coordinator", c.url,
                            "--token-file", c.token_file], work)
    tally.record(Case("control: vcp result of the real job", "accept"), fetched, c.sentinel)
    same = False
    try:
        same = (open(os.path.join(result_dir, "model.bin"), "rb").read()
                == open(os.path.join(local_out, "model.bin"), "rb").read())
    except OSError as e:
        fetched.text += str(e)
    tally.record(Case("the real job's model.bin equals vcp run's (no forged result stored)", "accept"),
                 Outcome(refused=not same, text="model.bin differs from vcp run's" if not same else ""))
    unfinished = [j.job_id for j in c.client.ListJobs(pb.ListJobsRequest(protocol_version=v), metadata=c.metadata, timeout=10).jobs
                  if j.state in (pb.JOB_STATE_QUEUED, pb.JOB_STATE_RUNNING)]
    tally.record(Case("the coordinator survived every submitted job (all finished, still answering)", "accept"),
                 Outcome(refused=bool(unfinished), text=f"unfinished: {unfinished}"), c.sentinel, c.alive())
    if c.sentinel in open(os.path.join(work, "worker.log"), errors="replace").read():
        tally.record(Case("the worker's log holds no sentinel", "accept"), Outcome(refused=False, text=c.sentinel), c.sentinel)

    fake_coordinator(vcp, work, tally)


# ---------------------------------------------------------------------------------------------
# A fake coordinator lying to `vcp result`
# ---------------------------------------------------------------------------------------------


def blake3_hex(data):
    from blake3 import blake3
    return blake3(data).hexdigest()


SCENARIOS = {
    # job id: (description, artefacts [(name, declared size, declared hash, bytes streamed)], keywords)
    "huge": ("declares a 2^62-byte artefact", [("model.bin", 2**62, "0" * 64, b"x")], ["2^62", str(2**62), "declares", "GiB"]),
    "more": ("streams more than it declares", [("model.bin", 10, None, b"y" * 1000)], ["more than", "declared"]),
    "short": ("streams less than it declares", [("model.bin", 1000, None, b"y" * 10)], ["corrupt", "declared"]),
    "hash": ("sends a wrong BLAKE3", [("model.bin", 5, "ab" * 32, b"hello")], ["corrupt", "BLAKE3"]),
    "traversal": ("names an artefact ../escape", [("../escape", 5, None, b"hello")], ["unsafe", "name"]),
    "absolute": ("names an artefact /tmp/escape-<id>", [("/tmp/escape-vcp-probe", 5, None, b"hello")], ["unsafe", "name"]),
    "dotfile": ("names an artefact .bashrc", [(".bashrc", 5, None, b"hello")], ["unsafe", "name"]),
    "empty-name": ("names an artefact with an empty name", [("", 5, None, b"hello")], ["unsafe", "name"]),
    "duplicate": ("lists one name twice", [("model.bin", 5, None, b"hello"), ("model.bin", 5, None, b"hello")], ["model.bin", "exists"]),
    "stream-error": ("fails the stream half way", [("model.bin", 10, None, None)], ["model.bin", "half", "INTERNAL", "coordinator"]),
    "not-succeeded": ("says the job failed", [], ["no result", "failed"]),
    "control": ("serves one honest artefact", [("model.bin", 5, None, b"hello")], []),
}


def fake_coordinator(vcp, work, tally):
    class Fake(rpc.ClientServiceServicer):
        def GetJob(self, request, context):
            description, artefacts, _ = SCENARIOS[request.job_id]
            state = pb.JOB_STATE_FAILED if request.job_id == "not-succeeded" else pb.JOB_STATE_SUCCEEDED
            return pb.JobStatus(protocol_version=PROTOCOL, job_id=request.job_id, name="fake",
                                kind="extra-trees", state=state, message="fake failure",
                                artifacts=[pb.Artifact(name=n, size=s, blake3=h or blake3_hex(d or b""))
                                           for n, s, h, d in artefacts])

        def GetArtifact(self, request, context):
            _, artefacts, _ = SCENARIOS[request.job_id]
            data = next(d for n, _, _, d in artefacts if n == request.name)
            if data is None:
                yield pb.ArtifactChunk(protocol_version=PROTOCOL, data=b"half")
                context.abort(grpc.StatusCode.INTERNAL, "the fake coordinator broke the stream half way")
            for i in range(0, len(data), 100):
                yield pb.ArtifactChunk(protocol_version=PROTOCOL, data=data[i:i + 100])

    server = grpc.server(concurrent.futures.ThreadPoolExecutor(max_workers=4))
    rpc.add_ClientServiceServicer_to_server(Fake(), server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        for job_id, (description, _, keywords) in SCENARIOS.items():
            out = os.path.join(work, "fake-result", job_id)
            outcome = run_cli(vcp, ["result", job_id, "-o", out, "--coordinator",
                                    f"http://127.0.0.1:{port}"], work, timeout=30)
            expect = "accept" if job_id == "control" else "refuse"
            tally.record(Case(f"vcp result from a fake coordinator that {description}", expect, keywords), outcome)
            escaped = [p for p in (os.path.join(work, "fake-result", "escape"), "/tmp/escape-vcp-probe")
                       if os.path.exists(p)]
            if escaped:
                tally.record(Case(f"vcp result ({job_id}) wrote outside its directory", "refuse"),
                             Outcome(refused=False, text=f"wrote {escaped}"))
    finally:
        server.stop(0)
