// Outputs never touch inputs (issue 30, item 1): one check, called by every command before it
// writes anything, that refuses an output path which is one of the command's inputs, lies inside a
// folder whose every file the command reads, would replace a file of a reference database or
// query set, or is another of its outputs. Paths are compared resolved (weakly_canonical:
// symlinks followed, "." and ".." removed) and, for files that exist, by identity (st_dev,
// st_ino), so a symlink or a hard link to an input is refused too.
#pragma once

#include <string>
#include <vector>

namespace rim {

// Refuses (rim::Error naming `command` and both paths, as given and resolved):
//   - an output that is an input (same resolved path, or the same existing file);
//   - an output inside one of `input_trees`, folders every file of which the command reads
//     (a database's images/ and coords/);
//   - an output that is another output.
// Empty paths are skipped. An output inside a folder input is allowed (writing a new file into a
// database folder, e.g. <db>/index-rim, is what some commands are for): the command names the
// files of that folder it reads as inputs (e.g. <db>/views.csv).
void CheckOutputsAgainstInputs(const std::string& command, const std::vector<std::string>& inputs,
                               const std::vector<std::string>& outputs,
                               const std::vector<std::string>& input_trees = {});

// Refuses an output that would replace an existing file of a reference database or query set
// (a folder holding views.csv, queries.csv or area.json): its manifests (views*.csv,
// queries.csv, area.json) or a file under its images/, coords/ or index-*/ folders. For the
// commands that write no database (export, pack, encode, match, mine, the trainers): a new file
// in such a folder is allowed, one of the database's is not.
void CheckOutputsAreNotDatabaseFiles(const std::string& command,
                                     const std::vector<std::string>& outputs);

// The files a command reads from a reference database or query set folder `dir`: the folder
// itself, its manifests (views.csv, queries.csv, area.json); the folders read whole (images/,
// coords/) are appended to `trees` when given.
std::vector<std::string> DatabaseInputs(const std::string& dir,
                                        std::vector<std::string>* trees = nullptr);

}  // namespace rim
