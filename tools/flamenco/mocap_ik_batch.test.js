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

// Settings as Flamenco submits them: the job type's defaults, overridden by the submitter's values.
function compile(overrides) {
    const jt = load();
    const settings = {};
    for (const s of jt.JOB_TYPE.settings) {
        if (s.default !== undefined) settings[s.key] = s.default;
    }
    Object.assign(settings, {output: "/farm/out", cli: "/farm/addons/mocap_ik/cli.py"}, overrides);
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
        args: ["-b", "--factory-startup", "--python", "/farm/addons/mocap_ik/cli.py", "--", "bake",
            "/farm/clips/walk.bvh", "--chain", "THORAX", "--orientation", "--target-offset", "0,-0.05,0",
            "--format", "bvh,json", "--output", "/farm/out", "--jobs", "1", "--resume",
            "--summary", "/farm/out/summaries/bake-1-of-1.json"],
    });
    assert.equal(merge.name, "merge-summaries");
    assert.deepEqual(plain(merge.commands[0].parameters.args.slice(-3)), ["--", "merge", "/farm/out"]);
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
