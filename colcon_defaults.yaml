# A root package.xml stops colcon from descending into msg_defs/; list both base paths.
build: {base-paths: [".", "msg_defs"]}
test: {base-paths: [".", "msg_defs"]}
list: {base-paths: [".", "msg_defs"]}
