# Several collector processes (TorchRL MultiSyncCollector via Collector(num_collectors=N));
# policy weights, a fine-tuned encoder included, are synced after every batch.
backend: process
num_collectors: 2
