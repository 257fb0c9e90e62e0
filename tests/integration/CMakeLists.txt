# integration tests are added with the daemon
