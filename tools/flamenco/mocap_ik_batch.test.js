// SPDX-License-Identifier: GPL-3.0-or-later
//
// Tests of the Flamenco job type with Node's built-in test runner (node --test tools/flamenco).
// The job type runs inside Flamenco's JavaScript engine with the job-authoring globals Flamenco
// documents (`author.Task(name, type)` with `addCommand` / `addDependency`, `author.Command(type,
// parameters)`, `job.settings` / `job.addTask`, `path`, `print`); here a small stand-in provides them.

"use strict";

const assert = require("node:assert/strict");
const fs = require("node:fs");
const nodePath = require("node:path");
const test = require("node:test");
const vm = require("node:vm");

const FILE = nodePath.join(__dirname, "mocap_ik_batch.js");

// Values made inside the vm context have that context's prototypes: compare plain copies.
function plain(value) {
    return JSON.parse(JSON.stringify(value));
}

function load() {
    const printed = [];
    const author = {
        Task(name, type) {
            return {
                name, type, commands: [], dependencies: [],
                addCommand(command) { this.commands.push(command); },
                addDependency(task) { this.dependencies.push(task); },
            };
        },
        Command(type, parameters) { return {type, parameters}; },
    };
    const context = vm.createContext({author, path: nodePath.posix, print: (...a) => printed.push(a.join(" "))});
    vm.runInContext(fs.readFileSync(FILE, "utf8"), context, {filename: FILE});
    return {
        JOB_TYPE: vm.runInContext("JOB_TYPE", context),
        compileJob: vm.runInContext("compileJob", context),
        splitArgs: vm.runInContext("splitArgs", context),
        printed,
    };
}

// Settings as a job submitted through the Manager's API has them: only what the submitter gives (the
// Manager fills in no defaults; compileJob does).
function compile(overrides) {
    const jt = load();
    const settings = {output: "/farm/out", cli: "/farm/addons/mocap_ik/cli.py", ...overrides};
    const tasks = [];
    const job = {name: "test", created: new Date(0), settings, addTask(t) { tasks.push(t); }};
    jt.compileJob(job);
    return {tasks, printed: jt.printed, settings};
}

function clipsOf(task) {
    const args = task.commands[0].parameters.args;
    const start = args.indexOf("bake") + 1;
    const out = [];
    for (let i = start; i < args.length && args[i].endsWith(".bvh"); i++) out.push(args[i]);
    return out;
}

function names(n) {
    return Array.from({length: n}, (_, i) => `/farm/clips/take_${String(i).padStart(4, "0")}.bvh`);
}

test("the job type declares its settings", () => {
    const {JOB_TYPE} = load();
    assert.equal(JOB_TYPE.label, "Mocap IK Batch");
    const keys = plain(JOB_TYPE.settings.map((s) => s.key));
    assert.deepEqual(keys, ["clips", "clip_count", "chunk_size", "output", "batch_args", "cli", "blender",
        "jobs_per_task"]);
    for (const s of JOB_TYPE.settings) {
        assert.ok(["string", "int32", "float", "bool"].includes(s.type), s.key);
        assert.equal(typeof s.description, "string", s.key);
    }
    assert.deepEqual(plain(JOB_TYPE.settings.filter((s) => s.required).map((s) => s.key)), ["clips", "output", "cli"]);
});

test("1 clip: one bake task with the full command line, then the merge", () => {
    const {tasks, printed} = compile({clips: "/farm/clips/walk.bvh"});
    assert.equal(tasks.length, 2);
    const [bake, merge] = tasks;
    assert.equal(bake.name, "bake-1-of-1");
    assert.equal(bake.type, "blender");
    assert.equal(bake.commands.length, 1);
    assert.equal(bake.commands[0].type, "exec");
    assert.deepEqual(plain(bake.commands[0].parameters), {
        exe: "{blender}",
        args: ["-b", "--factory-startup", "--python-exit-code", "1", "--python", "/farm/addons/mocap_ik/cli.py",
            "--", "bake", "/farm/clips/walk.bvh", "--chain", "THORAX", "--orientation", "--target-offset",
            "0,-0.05,0", "--format", "bvh,json", "--output", "/farm/out", "--jobs", "1", "--resume",
            "--allow-failed-clips", "--summary", "/farm/out/summaries/bake-1-of-1.json"],
    });
    assert.equal(merge.name, "merge-summaries");
    assert.deepEqual(plain(merge.commands[0].parameters.args.slice(-4)),
        ["--", "merge", "/farm/out", "--allow-failed-clips"]);
    assert.deepEqual(merge.dependencies, [bake]);
    assert.match(printed.join("\n"), /1 bake tasks/);
});

test("7 clips in chunks of 3: 3 tasks of 3, 3 and 1 clips, each clip once, in order", () => {
    const clips = names(7);
    const {tasks} = compile({clips: clips.join("\n"), chunk_size: 3, jobs_per_task: 2});
    const bakes = tasks.slice(0, -1);
    assert.deepEqual(bakes.map((t) => t.name), ["bake-1-of-3", "bake-2-of-3", "bake-3-of-3"]);
    assert.deepEqual(bakes.map((t) => clipsOf(t).length), [3, 3, 1]);
    assert.deepEqual(bakes.flatMap(clipsOf), clips);
    for (const t of bakes) {
        const args = t.commands[0].parameters.args;
        assert.equal(args[args.indexOf("--jobs") + 1], "2");
        assert.equal(args[args.indexOf("--summary") + 1], `/farm/out/summaries/${t.name}.json`);
    }
    assert.deepEqual(tasks.at(-1).dependencies, bakes);
});

test("1,000 clips in chunks of 10: 100 tasks with padded names, all clips once, one merge", () => {
    const clips = names(1000);
    const {tasks} = compile({clips: clips.join(";"), chunk_size: 10});
    const bakes = tasks.slice(0, -1);
    assert.equal(bakes.length, 100);
    assert.equal(bakes[0].name, "bake-001-of-100");
    assert.equal(bakes[99].name, "bake-100-of-100");
    assert.equal(new Set(bakes.map((t) => t.name)).size, 100);
    assert.deepEqual(bakes.flatMap(clipsOf), clips);
    assert.ok(bakes.every((t) => clipsOf(t).length === 10));
    const summaries = bakes.map((t) => t.commands[0].parameters.args.at(-1));
    assert.ok(summaries.every((s) => s.endsWith(".json")));
    assert.equal(new Set(summaries).size, 100);
    assert.equal(tasks.at(-1).dependencies.length, 100);
});

test("a folder or glob with a clip count: one --shard K/N task per chunk, the pattern passed through", () => {
    const {tasks} = compile({clips: "/farm/clips/*.bvh", clip_count: 1000, chunk_size: 10});
    const bakes = tasks.slice(0, -1);
    assert.equal(bakes.length, 100);
    bakes.forEach((t, k) => {
        const args = t.commands[0].parameters.args;
        assert.equal(args[args.indexOf("bake") + 1], "/farm/clips/*.bvh");
        assert.equal(args[args.indexOf("--shard") + 1], `${k + 1}/100`);
    });
    const one = compile({clips: "/farm/clips"}).tasks;  // no count: one task for the whole folder
    assert.equal(one.length, 2);
    assert.ok(!one[0].commands[0].parameters.args.includes("--shard"));
});

test("batch arguments are split like a shell; reserved ones and empty clip lists are refused", () => {
    const {splitArgs} = load();
    assert.deepEqual(plain(splitArgs(`--target-path "/farm/paths/{clip} v2.csv" --set 'mode=SEED' a\\ b`)),
        ["--target-path", "/farm/paths/{clip} v2.csv", "--set", "mode=SEED", "a b"]);
    assert.throws(() => splitArgs(`--set "mode=SEED`), /unclosed/);
    assert.throws(() => compile({clips: "/farm/a.bvh", batch_args: "--jobs 4"}), /--jobs is set by the job type/);
    assert.throws(() => compile({clips: " ;\n "}), /clips/);
    const custom = compile({clips: "/farm/a.bvh", blender: "/opt/blender-4.2/blender"}).tasks[0];
    assert.equal(custom.commands[0].parameters.exe, "/opt/blender-4.2/blender");
});

// ---------------------------------------------------------------------------------------------------
// A farm that follows Flamenco's documented failure rules (docs: Usage > Failure Handling; the Manager's
// defaults task_fail_after_softfail_count: 3, blocklist_threshold: 3, and its task state machine):
// - a task fails when a command exits with a non-zero status (`exec`: "succeeds when the executable exit
//   status is 0, and fails otherwise"), or cannot start its executable;
// - a Worker gets to fail a task once: the task is soft-failed and another Worker may take it; when
//   task_fail_after_softfail_count Workers have failed it, it is failed;
// - a Worker that fails blocklist_threshold tasks of one type in a job is blocklisted for that type in
//   that job;
// - the job fails when 10% of its tasks have failed (integer percentage), or when no Worker is left that
//   may run a task type it still needs; a failed job cancels its queued and soft-failed tasks;
// - a task runs when the tasks it depends on are completed; the job is completed when all its tasks are.
// A job that can neither finish nor fail (a task waits on a failed one) ends "stuck".

const FLAMENCO = {taskFailAfterSoftfailCount: 3, blocklistThreshold: 3, taskFailJobPercentage: 10};

function runFarm(tasks, workers, execute) {
    const state = new Map(tasks.map((t) => [t, {status: "queued", failedBy: new Set(), runs: 0}]));
    const failures = new Map();  // `${worker}|${task type}` -> failures in this job
    const blocked = new Set();
    let job = "active";
    const runnable = (t) => ["queued", "soft-failed"].includes(state.get(t).status)
        && t.dependencies.every((d) => state.get(d).status === "completed");
    const mayRun = (w, t) => !state.get(t).failedBy.has(w.name) && !blocked.has(`${w.name}|${t.type}`);
    const failJob = () => {
        job = "failed";
        for (const s of state.values()) if (["queued", "soft-failed"].includes(s.status)) s.status = "canceled";
    };
    while (job === "active") {
        let ran = false;
        for (const w of workers) {
            if (job !== "active") break;
            const task = tasks.find((t) => runnable(t) && mayRun(w, t));
            if (!task) continue;
            ran = true;
            const s = state.get(task);
            s.runs++;
            let code = 0;
            for (const command of task.commands) {
                code = execute(w, task, command);
                if (code !== 0) break;
            }
            if (code === 0) {
                s.status = "completed";
                if ([...state.values()].every((x) => x.status === "completed")) job = "completed";
                continue;
            }
            s.failedBy.add(w.name);
            const key = `${w.name}|${task.type}`;
            failures.set(key, (failures.get(key) || 0) + 1);
            if (failures.get(key) >= FLAMENCO.blocklistThreshold) blocked.add(key);
            s.status = s.failedBy.size >= FLAMENCO.taskFailAfterSoftfailCount ? "failed" : "soft-failed";
            const failed = [...state.values()].filter((x) => x.status === "failed").length;
            if (Math.floor(failed / tasks.length * 100) >= FLAMENCO.taskFailJobPercentage) failJob();
            else if (!workers.some((x) => !blocked.has(`${x.name}|${task.type}`))) failJob();  // no Worker left
        }
        if (!ran && job === "active") {
            // Nothing more can run: a runnable task no Worker may take means no Worker is left for it.
            job = tasks.some(runnable) ? "failed" : "stuck";
            if (job === "failed") failJob();
        }
    }
    return {job, tasks: new Map(tasks.map((t) => [t.name, state.get(t)])), blocked};
}

// The batch command on a Worker, as the Python tests pin it (blender_tests/test_cli.py): `bake` writes its
// summary and exits 1 when a clip failed, 0 with --allow-failed-clips; `merge` counts and lists the failed
// clips at the end of its log, with the same exit rule. Blender itself: a missing executable cannot
// start; a --python script that cannot be read makes Blender print an error and exit 0, unless
// --python-exit-code N comes before it (then N). Checked with Blender 3.4.1.
function fakeWorker(name, {blender = true, addon = true} = {}) {
    return {name, blender, addon};
}

function batchCommand(badClips, files, logs) {
    return (worker, task, command) => {
        assert.equal(command.type, "exec");
        if (!worker.blender || command.parameters.exe !== "{blender}") return 127;
        const args = command.parameters.args;
        const py = args.indexOf("--python");
        const exitCode = args.indexOf("--python-exit-code");
        if (!worker.addon) return exitCode >= 0 && exitCode < py ? Number(args[exitCode + 1]) : 0;
        const cli = args.slice(args.indexOf("--") + 1);
        const allow = cli.includes("--allow-failed-clips");
        const log = [];
        logs.set(task.name, log);
        if (cli[0] === "bake") {
            const clips = cli.filter((a) => a.endsWith(".bvh"));
            const results = clips.map((c) => badClips.has(c)
                ? {clip: c, status: "failed", reason: "line 6: expected OFFSET"} : {clip: c, status: "ok"});
            files.set(cli[cli.indexOf("--summary") + 1], results);
            const failed = results.filter((r) => r.status === "failed");
            for (const r of failed) log.push(`  ${r.clip}: ${r.reason}`);
            return failed.length && !allow ? 1 : 0;
        }
        assert.equal(cli[0], "merge");
        const parts = [...files.entries()].filter(([p]) => p.startsWith(`${cli[1]}/summaries/`));
        if (!parts.length) return 2;
        const results = parts.flatMap(([, r]) => r);
        const failed = results.filter((r) => r.status === "failed");
        if (failed.length) log.push(`FAILED: ${failed.length} of ${results.length} clips could not be baked`);
        log.push(`${results.length - failed.length} ok, ${failed.length ? failed.length + " FAILED" : "0 failed"}`);
        return failed.length && !allow ? 1 : 0;
    };
}

function farmJob({clips = 100, chunk = 10, bad = [], workers}) {
    const list = names(clips);
    const badClips = new Set(bad.map((k) => list[k]));
    const {tasks} = compile({clips: list.join("\n"), chunk_size: chunk});
    const files = new Map();
    const logs = new Map();
    const result = runFarm(tasks, workers, batchCommand(badClips, files, logs));
    return {...result, logs, files};
}

test("the farm model follows Flamenco's rules: a task that always fails is retried by 3 Workers, then fails " +
    "the job at 10% of its tasks and cancels the rest", () => {
    const task = (name) => ({name, type: "blender", commands: [{type: "exec", parameters: {}}], dependencies: []});
    const tasks = Array.from({length: 10}, (_, k) => task(`t${k}`));
    const workers = ["w1", "w2", "w3", "w4"].map((n) => fakeWorker(n));
    const run = runFarm(tasks, workers, (w, t) => (t.name === "t0" ? 1 : 0));
    assert.equal(run.job, "failed");  // 1 of 10 tasks = 10%
    assert.equal(run.tasks.get("t0").runs, 3);
    assert.equal(run.tasks.get("t0").status, "failed");
    const one = runFarm(tasks, [fakeWorker("w1")], (w, t) => (t.name === "t5" ? 1 : 0));
    assert.equal(one.job, "failed");  // one Worker: nobody else may take the soft-failed task
    assert.ok([...one.tasks.values()].some((s) => s.status === "canceled"));
});

for (const workers of [1, 3]) {
    test(`bad clips are results: with ${workers} Worker(s) every task completes once, the merge counts them`, () => {
        const farm = Array.from({length: workers}, (_, k) => fakeWorker(`w${k + 1}`));
        // 1 bad clip, then a bad clip in 30 of the 100 tasks (way over Flamenco's 10% and blocklist thresholds).
        for (const bad of [[25], Array.from({length: 30}, (_, k) => k * 30 + 7)]) {
            const run = farmJob({clips: 1000, chunk: 10, bad, workers: farm});
            assert.equal(run.job, "completed", `${bad.length} bad clips`);
            assert.ok([...run.tasks.values()].every((s) => s.status === "completed" && s.runs === 1));
            assert.equal(run.blocked.size, 0);
            const mergeLog = run.logs.get("merge-summaries");
            assert.equal(mergeLog.at(-1), `${1000 - bad.length} ok, ${bad.length} FAILED`);
            assert.equal(mergeLog.at(-2), `FAILED: ${bad.length} of 1000 clips could not be baked`);
            const task = run.tasks.get("bake-003-of-100");
            assert.equal(task.status, "completed");
            if (bad.length === 1) assert.match(run.logs.get("bake-003-of-100")[0], /take_0025\.bvh: line 6/);
        }
    });
}

test("a Worker that cannot run the batch fails its tasks and is blocklisted; the other Workers finish the job", () => {
    for (const broken of [fakeWorker("no-blender", {blender: false}), fakeWorker("no-addon", {addon: false})]) {
        const run = farmJob({clips: 100, chunk: 10, bad: [3], workers: [broken, fakeWorker("ok")]});
        assert.equal(run.job, "completed", broken.name);
        assert.ok(run.blocked.has(`${broken.name}|blender`), broken.name);  // 3 failed tasks
        assert.ok([...run.tasks.values()].every((s) => s.status === "completed"));
        assert.equal(run.logs.get("merge-summaries").at(-1), "99 ok, 1 FAILED");
        const alone = farmJob({clips: 100, chunk: 10, workers: [broken]});
        assert.equal(alone.job, "failed", `${broken.name} alone`);  // not a silent "completed" without outputs
    }
});

// ---------------------------------------------------------------------------------------------------
// docs/farm.md: the submit example and the settings table, checked against the job type itself.

const FARM_MD = nodePath.join(__dirname, "..", "..", "docs", "farm.md");

// Flamenco names a job type after its script file: the stem with "_" replaced by "-" (job_compilers:
// filenameToJobType).
function jobTypeName(file) {
    return nodePath.basename(file, nodePath.extname(file)).replace(/_/g, "-");
}

function documentedSubmission() {
    const text = fs.readFileSync(FARM_MD, "utf8");
    const match = /curl -X POST \S+\/api\/v3\/jobs [^\n]*-d '(\{[\s\S]*?\})'/.exec(text);
    assert.ok(match, "docs/farm.md has a curl submit example");
    return {text, body: JSON.parse(match[1])};
}

test("docs/farm.md: the submit example names this job type and only its settings, with their types", () => {
    const {JOB_TYPE} = load();
    const {text, body} = documentedSubmission();
    assert.equal(jobTypeName(FILE), "mocap-ik-batch");
    assert.equal(body.type, jobTypeName(FILE));
    const declared = new Map(JOB_TYPE.settings.map((s) => [s.key, s]));
    for (const [key, value] of Object.entries(body.settings)) {
        assert.ok(declared.has(key), `unknown setting ${key}`);
        const type = declared.get(key).type;
        assert.equal(typeof value, type === "int32" || type === "float" ? "number" : type === "bool" ? "boolean"
            : "string", key);
    }
    for (const s of JOB_TYPE.settings.filter((x) => x.required)) assert.ok(s.key in body.settings, s.key);
    // The example compiles as submitted (no defaults added here: the Manager adds none for API submissions).
    const tasks = [];
    load().compileJob({name: body.name, settings: {...body.settings}, addTask(t) { tasks.push(t); }});
    assert.equal(tasks.length, Math.ceil(body.settings.clip_count / body.settings.chunk_size) + 1);
    // The settings table lists exactly the job type's settings.
    const table = [...text.matchAll(/^\| `([a-z_]+)` \|/gm)].map((m) => m[1]);
    assert.deepEqual(table, plain(JOB_TYPE.settings.map((s) => s.key)));
});

test("settings left out get the job type's defaults; a missing required one or a bad number refuses the job", () => {
    // Only the two settings without a default: clips and output.
    const {tasks} = compile({clips: "/farm/clips/walk.bvh", cli: undefined});
    const args = plain(tasks[0].commands[0].parameters.args);
    assert.equal(tasks[0].commands[0].parameters.exe, "{blender}");
    assert.equal(args[args.indexOf("--python") + 1], "{mocap_ik}/cli.py");
    assert.equal(args[args.indexOf("--jobs") + 1], "1");
    assert.deepEqual(args.slice(args.indexOf("/farm/clips/walk.bvh") + 1, args.indexOf("--output")),
        ["--chain", "THORAX", "--orientation", "--target-offset", "0,-0.05,0", "--format", "bvh,json"]);
    assert.equal(compile({clips: names(25).join(";")}).tasks.length, 3 + 1);  // chunk_size 10 by default
    assert.equal(compile({clips: "/farm/clips", clip_count: 25}).tasks.length, 3 + 1);
    assert.throws(() => compile({clips: "/farm/a.bvh", output: undefined}), /^Error: output: this setting is required/);
    assert.throws(() => compile({output: "/farm/out"}), /^Error: clips: this setting is required/);
    assert.throws(() => compile({clips: "/farm/a.bvh", output: " "}), /output: this setting is required/);
    assert.throws(() => compile({clips: "/farm/a.bvh", chunk_size: 0}), /chunk_size: expected a whole number >= 1, got 0/);
    assert.throws(() => compile({clips: "/farm/a.bvh", jobs_per_task: "two"}), /jobs_per_task: expected a whole number/);
    assert.throws(() => compile({clips: "/farm/a.bvh", clip_count: 2.5}), /clip_count: expected a whole number >= 0/);
});
