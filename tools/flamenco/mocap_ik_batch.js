// SPDX-License-Identifier: GPL-3.0-or-later
//
// Flamenco job type: bake BVH clips with the Mocap IK batch command, one task per chunk of clips.
//
// Install: copy this file into the `scripts` folder next to the flamenco-manager executable and
// restart the Manager (see docs/farm.md). Every task runs, on a Worker,
//
//   {blender} -b --factory-startup --python-exit-code 1 --python <cli> -- bake <clips...> <batch args>
//             --output <dir> --jobs <n> --resume --allow-failed-clips --summary <dir>/summaries/<task>.json
//
// and a last task merges the per-task summaries into <dir>/summary.json. Paths are as the Workers
// see them (shared storage); Flamenco's two-way variables such as {blender} are replaced per Worker.
//
// Failures: a clip that cannot be baked is a result, not a task failure (--allow-failed-clips): the
// task exits 0 and names the clip with its reason in its log and summary, and the merge task counts
// and lists the failed clips at the end of its log and in summary.json. A task fails (and Flamenco
// retries it elsewhere and blocklists the Worker as usual) only when the Worker cannot run it:
// Blender missing, cli.py not found (--python-exit-code 1: Blender would exit 0), the output folder
// not writable.

const JOB_TYPE = {
    label: "Mocap IK Batch",
    description: "Bake BVH motion-capture clips with Mocap IK (import, hand target, bake, export)",
    settings: [
        {
            key: "clips", type: "string", required: true, visible: "submission",
            description: "Clips as the Workers see them: one folder or glob (with 'Clip Count'), or a list " +
                "of .bvh files separated by newlines or ';'",
        },
        {
            key: "clip_count", type: "int32", default: 0, visible: "submission",
            description: "How many clips the folder or glob holds (0: one task for all of them); " +
                "ignored for a list",
        },
        {
            key: "chunk_size", type: "int32", default: 10, propargs: {min: 1}, visible: "submission",
            description: "Clips per task",
        },
        {
            key: "output", type: "string", subtype: "dir_path", required: true, visible: "submission",
            description: "Shared folder for the outputs (<clip>.bvh/.blend/.json) and summaries",
        },
        {
            key: "batch_args", type: "string", visible: "submission",
            default: "--chain THORAX --orientation --target-offset 0,-0.05,0 --format bvh,json",
            description: "Arguments of 'cli.py bake' other than the clips, --output, --jobs, --resume, --shard, " +
                "--summary and --allow-failed-clips (quote arguments with spaces)",
        },
        {
            key: "cli", type: "string", required: true, visible: "submission",
            default: "{mocap_ik}/cli.py",
            description: "cli.py of the Mocap IK add-on on the Workers (a Manager variable works, e.g. {mocap_ik})",
        },
        {
            key: "blender", type: "string", default: "{blender}", visible: "submission",
            description: "Blender executable on the Workers (3.4 or newer)",
        },
        {
            key: "jobs_per_task", type: "int32", default: 1, propargs: {min: 1}, visible: "submission",
            description: "Blender worker processes per task (--jobs)",
        },
    ],
};

// Split a command-line string like a POSIX shell does for words and quotes (no variables, no globbing).
function splitArgs(text) {
    const out = [];
    let word = null;
    let quote = null;
    for (let i = 0; i < text.length; i++) {
        const c = text[i];
        if (quote) {
            if (c === quote) {
                quote = null;
            } else if (c === "\\" && quote === '"' && i + 1 < text.length) {
                word += text[++i];
            } else {
                word += c;
            }
        } else if (c === "'" || c === '"') {
            quote = c;
            word = word === null ? "" : word;
        } else if (c === "\\" && i + 1 < text.length) {
            word = (word === null ? "" : word) + text[++i];
        } else if (/\s/.test(c)) {
            if (word !== null) {
                out.push(word);
                word = null;
            }
        } else {
            word = (word === null ? "" : word) + c;
        }
    }
    if (quote) {
        throw new Error(`batch_args: unclosed ${quote} quote in ${JSON.stringify(text)}`);
    }
    if (word !== null) {
        out.push(word);
    }
    return out;
}

// The clips setting as a list: several entries (newline or ';' separated) are files; one entry may be
// a folder or glob, which only the Workers can expand.
function parseClips(text) {
    return String(text || "").split(/[\n;]/).map((s) => s.trim()).filter((s) => s.length > 0);
}

const RESERVED = ["--output", "--jobs", "--resume", "--shard", "--summary", "--allow-failed-clips"];

function checkBatchArgs(args) {
    for (const a of args) {
        const name = a.split("=")[0];
        if (RESERVED.indexOf(name) >= 0) {
            throw new Error(`batch_args: ${name} is set by the job type, leave it out`);
        }
    }
}

function pad(n, width) {
    let s = String(n);
    while (s.length < width) {
        s = "0" + s;
    }
    return s;
}

function blenderCommand(settings, cliArgs) {
    return author.Command("exec", {
        exe: settings.blender,
        // --python-exit-code before --python: a cli.py that cannot be read (or raises) fails the task;
        // without it Blender prints the error and exits 0.
        args: ["-b", "--factory-startup", "--python-exit-code", "1", "--python", settings.cli, "--"].concat(cliArgs),
    });
}

// The job's settings with the job type's defaults for those left out. The Manager applies no defaults to a
// job submitted through its API (only the Blender add-on's form fills them in), so compileJob does: a
// missing setting with a default gets it, a missing required one without a default refuses the job, and
// whole-number settings must be whole numbers within their range.
function withDefaults(given) {
    const settings = {};
    for (const s of JOB_TYPE.settings) {
        let value = given ? given[s.key] : undefined;
        const missing = value === undefined || value === null || (s.required && String(value).trim() === "");
        if (missing) {
            if (s.default === undefined) {
                if (s.required) {
                    throw new Error(`${s.key}: this setting is required (${s.description})`);
                }
                continue;
            }
            value = s.default;
        }
        if (s.type === "int32") {
            const n = Number(value);
            const min = s.propargs && s.propargs.min !== undefined ? s.propargs.min : 0;
            if (!Number.isInteger(n) || n < min) {
                throw new Error(`${s.key}: expected a whole number >= ${min}, got ${JSON.stringify(value)}`);
            }
            value = n;
        }
        settings[s.key] = value;
    }
    return settings;
}

function compileJob(job) {
    const settings = withDefaults(job.settings);
    const clips = parseClips(settings.clips);
    if (clips.length === 0) {
        throw new Error("clips: give a folder, a glob or a list of .bvh files");
    }
    const chunkSize = settings.chunk_size;
    const jobs = settings.jobs_per_task;
    const batchArgs = splitArgs(settings.batch_args || "");
    checkBatchArgs(batchArgs);
    const output = settings.output;
    const summaries = path.join(output, "summaries");

    // One chunk per task: its name, its clip arguments, and extra arguments (--shard for a folder/glob).
    const chunks = [];
    if (clips.length === 1 && settings.clip_count > 0) {
        const n = Math.ceil(settings.clip_count / chunkSize);
        for (let k = 1; k <= n; k++) {
            chunks.push({name: `bake-${pad(k, String(n).length)}-of-${n}`, clips: clips,
                extra: ["--shard", `${k}/${n}`]});
        }
    } else if (clips.length === 1) {
        chunks.push({name: "bake-1-of-1", clips: clips, extra: []});
    } else {
        const n = Math.ceil(clips.length / chunkSize);
        for (let k = 0; k < n; k++) {
            chunks.push({name: `bake-${pad(k + 1, String(n).length)}-of-${n}`,
                clips: clips.slice(k * chunkSize, (k + 1) * chunkSize), extra: []});
        }
    }

    const bakeTasks = [];
    for (const chunk of chunks) {
        const task = author.Task(chunk.name, "blender");
        task.addCommand(blenderCommand(settings, ["bake"].concat(chunk.clips, batchArgs, chunk.extra, [
            "--output", output, "--jobs", String(jobs), "--resume", "--allow-failed-clips",
            "--summary", path.join(summaries, `${chunk.name}.json`),
        ])));
        job.addTask(task);
        bakeTasks.push(task);
    }
    const merge = author.Task("merge-summaries", "misc");
    merge.addCommand(blenderCommand(settings, ["merge", output, "--allow-failed-clips"]));
    for (const t of bakeTasks) {
        merge.addDependency(t);
    }
    job.addTask(merge);
    const what = clips.length === 1 ? clips[0] : `${clips.length} clips`;
    print(`Mocap IK batch: ${bakeTasks.length} bake tasks for ${what}`);
}
